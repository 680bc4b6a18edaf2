"""Ionosphere and troposphere models on GPS L1 (delays in metres, angles in radians).

* :func:`klobuchar_delay` — the broadcast (Klobuchar) model of IS-GPS-200 20.3.3.5.2.5, what a
  single-frequency receiver subtracts. Semicircle arithmetic as in the ICD.
* :func:`pierce_point`, :func:`iono_obliquity`, :func:`vertical_delay_shape` — the pieces of the
  simulator's *true* ionosphere: a vertical delay field on a thin shell (350 km), evaluated at the
  ionospheric pierce point of each ray and mapped with the thin-shell obliquity factor.
* :func:`tropo_zenith_delay`, :func:`tropo_mapping` — Saastamoinen zenith delay with a standard
  atmosphere (hydrostatic + wet, relative humidity 0.7, as RTKLIB's ``tropmodel``) and the
  RTCA DO-229 (MOPS) mapping function ``1.001 / sqrt(0.002001 + sin^2 el)``.
"""

from __future__ import annotations

import numpy as np

from coopnav.geodesy import C_LIGHT

__all__ = [
    "R_EARTH_MEAN",
    "klobuchar_delay",
    "pierce_point",
    "iono_obliquity",
    "vertical_delay_shape",
    "tropo_zenith_delay",
    "tropo_mapping",
]

R_EARTH_MEAN = 6371.0e3  #: spherical earth radius for the thin-shell ionosphere, m
_NIGHT_DELAY_S = 5.0e-9  # Klobuchar's constant night-time vertical delay, s


def _poly(coeffs: tuple[float, ...], x: np.ndarray) -> np.ndarray:
    return sum(c * x**n for n, c in enumerate(coeffs))


def klobuchar_delay(lat, lon, elevation, azimuth, tow_s, alpha, beta) -> np.ndarray:
    """Broadcast-model L1 ionospheric group delay (IS-GPS-200 20.3.3.5.2.5), m.

    Parameters
    ----------
    lat, lon : array_like
        Receiver geodetic latitude and longitude, rad.
    elevation, azimuth : array_like
        Satellite elevation and azimuth at the receiver, rad.
    tow_s : array_like
        GPS time of week (any multiple of a day may be added), s.
    alpha, beta : sequence of 4 floats
        Broadcast coefficients.

    Returns
    -------
    ndarray
        Delay, m (broadcast shape of the inputs).
    """
    el_sc = np.asarray(elevation, float) / np.pi
    psi = 0.0137 / (el_sc + 0.11) - 0.022
    phi_i = np.clip(np.asarray(lat, float) / np.pi + psi * np.cos(azimuth), -0.416, 0.416)
    lam_i = np.asarray(lon, float) / np.pi + psi * np.sin(azimuth) / np.cos(phi_i * np.pi)
    phi_m = phi_i + 0.064 * np.cos((lam_i - 1.617) * np.pi)
    t = np.mod(4.32e4 * lam_i + np.asarray(tow_s, float), 86400.0)
    F = 1.0 + 16.0 * (0.53 - el_sc) ** 3
    amp = np.maximum(_poly(tuple(alpha), phi_m), 0.0)
    per = np.maximum(_poly(tuple(beta), phi_m), 72000.0)
    x = 2.0 * np.pi * (t - 50400.0) / per
    day = amp * (1.0 - x**2 / 2.0 + x**4 / 24.0)
    delay_s = F * (_NIGHT_DELAY_S + np.where(np.abs(x) < 1.57, day, 0.0))
    return C_LIGHT * delay_s


def pierce_point(lat, lon, elevation, azimuth, shell_height_m: float = 350e3):
    """Ionospheric pierce point of a ray on a spherical thin shell.

    Parameters
    ----------
    lat, lon : array_like
        Receiver latitude and longitude, rad.
    elevation, azimuth : array_like
        Ray elevation and azimuth, rad.
    shell_height_m : float
        Shell height above the spherical earth, m.

    Returns
    -------
    lat_ipp, lon_ipp : ndarray
        Pierce-point latitude and longitude, rad.
    """
    elevation = np.asarray(elevation, float)
    lat = np.asarray(lat, float)
    ratio = R_EARTH_MEAN / (R_EARTH_MEAN + shell_height_m)
    psi = np.pi / 2.0 - elevation - np.arcsin(ratio * np.cos(elevation))  # earth-central angle
    sin_lat = np.sin(lat) * np.cos(psi) + np.cos(lat) * np.sin(psi) * np.cos(azimuth)
    lat_ipp = np.arcsin(np.clip(sin_lat, -1.0, 1.0))
    dlon = np.arcsin(np.clip(np.sin(psi) * np.sin(azimuth) / np.cos(lat_ipp), -1.0, 1.0))
    return lat_ipp, np.asarray(lon, float) + dlon


def iono_obliquity(elevation, shell_height_m: float = 350e3) -> np.ndarray:
    """Thin-shell slant/vertical factor ``1 / sqrt(1 - (R cos el / (R + h))^2)``."""
    ratio = R_EARTH_MEAN / (R_EARTH_MEAN + shell_height_m)
    return 1.0 / np.sqrt(1.0 - (ratio * np.cos(np.asarray(elevation, float))) ** 2)


def vertical_delay_shape(lat_ipp, lon_ipp, tow_s, alpha, beta) -> np.ndarray:
    """Smooth vertical L1 delay of Klobuchar's form at a pierce point, m.

    The same diurnal half-cosine in geomagnetic latitude and local time as the broadcast model,
    but evaluated exactly (no Taylor series, no approximate pierce point, no obliquity): the
    large-scale shape of the simulator's true vertical delay field.
    """
    lat_sc = np.asarray(lat_ipp, float) / np.pi
    lon_sc = np.asarray(lon_ipp, float) / np.pi
    phi_m = lat_sc + 0.064 * np.cos((lon_sc - 1.617) * np.pi)
    t = np.mod(4.32e4 * lon_sc + np.asarray(tow_s, float), 86400.0)
    amp = np.maximum(_poly(tuple(alpha), phi_m), 0.0)
    per = np.maximum(_poly(tuple(beta), phi_m), 72000.0)
    x = 2.0 * np.pi * (t - 50400.0) / per
    return C_LIGHT * (_NIGHT_DELAY_S + amp * np.where(np.abs(x) < np.pi / 2, np.cos(x), 0.0))


def tropo_zenith_delay(h_m, lat, humidity: float = 0.7) -> np.ndarray:
    """Saastamoinen zenith tropospheric delay with a standard atmosphere, m.

    Parameters
    ----------
    h_m : array_like
        Ellipsoidal height, m (clipped to [0, 10 km], as RTKLIB does).
    lat : array_like
        Latitude, rad.
    humidity : float
        Relative humidity in [0, 1].

    Returns
    -------
    ndarray
        Hydrostatic + wet zenith delay (about 2.4 m at sea level).
    """
    h = np.clip(np.asarray(h_m, float), 0.0, 1.0e4)
    pres = 1013.25 * (1.0 - 2.2557e-5 * h) ** 5.2568  # hPa
    temp = 15.0 - 6.5e-3 * h + 273.16  # K
    e_w = 6.108 * humidity * np.exp((17.15 * temp - 4684.0) / (temp - 38.45))  # hPa
    zhd = 0.0022768 * pres / (1.0 - 0.00266 * np.cos(2.0 * np.asarray(lat)) - 0.00028e-3 * h)
    zwd = 0.002277 * (1255.0 / temp + 0.05) * e_w
    return zhd + zwd


def tropo_mapping(elevation) -> np.ndarray:
    """RTCA DO-229 (MOPS) tropospheric mapping function (valid down to ~2 deg)."""
    s = np.sin(np.asarray(elevation, float))
    return 1.001 / np.sqrt(0.002001 + s * s)
