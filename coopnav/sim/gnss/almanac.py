"""GPS almanac: loading and Keplerian propagation (IS-GPS-200 section 20.3.3.4.3 / 20.3.3.5.2.1).

Time is *GPS time in seconds since the GPS epoch* (1980-01-06 00:00:00 UTC, no leap seconds),
``t_gps_s = 604800 * week + time_of_week``, with the full (not modulo-1024) week number.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from pathlib import Path

import numpy as np
import yaml

from coopnav.geodesy import C_LIGHT, GM_EARTH, OMEGA_IE
from coopnav.paths import data_path

__all__ = [
    "F_L1",
    "LAMBDA_L1",
    "SECONDS_PER_WEEK",
    "F_RELATIVISTIC",
    "Almanac",
    "load_almanac",
    "gps_seconds",
    "satellite_states",
    "rotate_earth",
]

F_L1 = 1575.42e6  #: GPS L1 carrier frequency, Hz
LAMBDA_L1 = C_LIGHT / F_L1  #: L1 wavelength, m (0.1903 m)
SECONDS_PER_WEEK = 604800.0
F_RELATIVISTIC = -4.442807633e-10  #: IS-GPS-200 relativistic constant F, s/m^0.5

_KEPLER_ITERATIONS = 8  # Newton from E0 = M converges to < 1e-15 rad for e < 0.03 in 4

# YAML field -> Almanac attribute
_FIELDS = {
    "prn": "prn",
    "health": "health",
    "eccentricity": "e",
    "toa_s": "toa_s",
    "inclination_rad": "i0",
    "raan_rate_rad_s": "omega_dot",
    "sqrt_a_m05": "sqrt_a",
    "raan_at_week_rad": "omega0",
    "arg_perigee_rad": "omega",
    "mean_anomaly_rad": "m0",
    "af0_s": "af0",
    "af1_s_s": "af1",
    "week": "week",
}


def gps_seconds(week: int, tow_s: float) -> float:
    """GPS time in seconds since the GPS epoch from a full week number and time of week."""
    if week < 0:
        raise ValueError(f"week: {week} must be >= 0 (full GPS week number)")
    if not 0.0 <= tow_s < SECONDS_PER_WEEK:
        raise ValueError(f"tow_s: {tow_s} outside [0, 604800) s")
    return float(week) * SECONDS_PER_WEEK + float(tow_s)


def _readonly(a: np.ndarray) -> np.ndarray:
    a = np.array(a, copy=True)
    a.setflags(write=False)
    return a


@dataclass(frozen=True)
class Almanac:
    """A GPS almanac: one entry per satellite, YUMA fields, SI units.

    Attributes
    ----------
    prn : ndarray (S,) int
        PRN number (the ``sv_id`` of the raw tables).
    health : ndarray (S,) int
        0 = healthy.
    e : ndarray (S,)
        Eccentricity.
    toa_s : ndarray (S,)
        Time of applicability, s of ``week``.
    i0 : ndarray (S,)
        Inclination, rad.
    omega_dot : ndarray (S,)
        Rate of right ascension, rad/s.
    sqrt_a : ndarray (S,)
        Square root of the semi-major axis, m^0.5.
    omega0 : ndarray (S,)
        Longitude of the ascending node at the weekly epoch ("right ascension at week"), rad.
    omega : ndarray (S,)
        Argument of perigee, rad.
    m0 : ndarray (S,)
        Mean anomaly at toa, rad.
    af0 : ndarray (S,)
        Clock bias, s.
    af1 : ndarray (S,)
        Clock drift, s/s.
    week : ndarray (S,) int
        Full GPS week of toa.
    klobuchar_alpha, klobuchar_beta : tuple of 4 floats
        Broadcast ionosphere coefficients (s, s/semicircle^n).
    source : str
        Where the almanac was read from.
    """

    prn: np.ndarray
    health: np.ndarray
    e: np.ndarray
    toa_s: np.ndarray
    i0: np.ndarray
    omega_dot: np.ndarray
    sqrt_a: np.ndarray
    omega0: np.ndarray
    omega: np.ndarray
    m0: np.ndarray
    af0: np.ndarray
    af1: np.ndarray
    week: np.ndarray
    klobuchar_alpha: tuple[float, float, float, float]
    klobuchar_beta: tuple[float, float, float, float]
    source: str = ""

    def __post_init__(self) -> None:
        n = None
        for f in fields(self):
            if f.name in ("klobuchar_alpha", "klobuchar_beta", "source"):
                continue
            a = np.asarray(getattr(self, f.name))
            if a.ndim != 1:
                raise ValueError(f"almanac.{f.name}: expected a 1-D array, got shape {a.shape}")
            if n is None:
                n = a.shape[0]
            if a.shape[0] != n:
                raise ValueError(f"almanac.{f.name}: {a.shape[0]} entries, expected {n}")
            if not np.all(np.isfinite(a)):
                raise ValueError(f"almanac.{f.name}: non-finite value ({self.source})")
            object.__setattr__(self, f.name, _readonly(a))
        if n == 0:
            raise ValueError("almanac: no satellites")
        if len(np.unique(self.prn)) != n:
            raise ValueError(f"almanac.prn: duplicate PRN ({self.source})")
        if np.any((self.e < 0.0) | (self.e >= 0.1)):
            raise ValueError(f"almanac.e: eccentricity outside [0, 0.1) ({self.source})")
        if np.any((self.sqrt_a < 4000.0) | (self.sqrt_a > 6500.0)):
            raise ValueError(f"almanac.sqrt_a: not a MEO orbit (m^0.5) ({self.source})")
        for name in ("klobuchar_alpha", "klobuchar_beta"):
            v = tuple(float(x) for x in getattr(self, name))
            if len(v) != 4 or not np.all(np.isfinite(v)):
                raise ValueError(f"almanac.{name}: expected 4 finite coefficients")
            object.__setattr__(self, name, v)

    @property
    def n_sat(self) -> int:
        """Number of satellites S."""
        return int(self.prn.shape[0])

    @property
    def toa_gps_s(self) -> np.ndarray:
        """Time of applicability as GPS seconds since the GPS epoch, (S,)."""
        return self.week * SECONDS_PER_WEEK + self.toa_s

    def healthy(self) -> Almanac:
        """The almanac restricted to healthy satellites (health == 0)."""
        return self.select(self.health == 0)

    def select(self, keep: np.ndarray) -> Almanac:
        """The almanac restricted to a boolean or index selection of satellites."""
        kw = {}
        for f in fields(self):
            v = getattr(self, f.name)
            kw[f.name] = v[keep] if isinstance(v, np.ndarray) else v
        return Almanac(**kw)


def load_almanac(path: str | Path | None = None) -> Almanac:
    """Read a YUMA-style YAML almanac (the format of ``data/gnss/gps_almanac.yaml``).

    Parameters
    ----------
    path : str or Path, optional
        Defaults to the shipped ``data/gnss/gps_almanac.yaml``.

    Returns
    -------
    Almanac
        All satellites of the file (use :meth:`Almanac.healthy` to drop unhealthy ones).

    Raises
    ------
    ValueError
        Missing file, field or value; the message names the file and the field.
    """
    path = Path(path) if path is not None else data_path("gnss", "gps_almanac.yaml")
    if not path.is_file():
        raise ValueError(f"path: almanac file {path} not found")
    try:
        doc = yaml.safe_load(path.read_text(encoding="utf-8"))
    except yaml.YAMLError as exc:
        raise ValueError(f"{path}: not valid YAML ({exc})") from exc
    if not isinstance(doc, dict) or not isinstance(doc.get("satellites"), list):
        raise ValueError(f"{path}: field 'satellites' (a list) is missing")
    cols: dict[str, list] = {v: [] for v in _FIELDS.values()}
    for j, sat in enumerate(doc["satellites"]):
        if not isinstance(sat, dict):
            raise ValueError(f"{path}: satellites[{j}] is not a mapping")
        for key, attr in _FIELDS.items():
            if key not in sat:
                raise ValueError(f"{path}: satellites[{j}] misses field '{key}'")
            try:
                cols[attr].append(float(sat[key]))
            except (TypeError, ValueError) as exc:
                raise ValueError(f"{path}: satellites[{j}].{key} is not a number") from exc
    iono = doc.get("ionosphere")
    if not isinstance(iono, dict) or "alpha" not in iono or "beta" not in iono:
        raise ValueError(f"{path}: field 'ionosphere' with 'alpha' and 'beta' is missing")
    arrays = {k: np.asarray(v, float) for k, v in cols.items()}
    for k in ("prn", "health", "week"):
        arrays[k] = arrays[k].astype(np.int64)
    try:
        return Almanac(**arrays, klobuchar_alpha=tuple(iono["alpha"]),
                       klobuchar_beta=tuple(iono["beta"]), source=str(path))
    except ValueError as exc:
        raise ValueError(f"{path}: {exc}") from exc


def rotate_earth(x_e: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """Express ECEF vectors in the ECEF frame of a later instant: ``R3(angle) @ x``.

    ``angle = OMEGA_IE * dt`` for a frame ``dt`` seconds later (the earth turned by ``angle``,
    so a fixed inertial point appears rotated by ``-angle`` about z).

    Parameters
    ----------
    x_e : ndarray (..., 3)
    angle : ndarray (...), rad
    """
    c, s = np.cos(angle), np.sin(angle)
    out = np.empty(np.broadcast_shapes(x_e.shape, np.shape(angle) + (3,)))
    out[..., 0] = c * x_e[..., 0] + s * x_e[..., 1]
    out[..., 1] = -s * x_e[..., 0] + c * x_e[..., 1]
    out[..., 2] = x_e[..., 2]
    return out


def satellite_states(
    almanac: Almanac, t_gps_s: float | np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Satellite ECEF position, velocity and clock from the almanac (IS-GPS-200 algorithm).

    Mean motion ``n = sqrt(GM/A^3)``, Kepler's equation ``M = E - e sin E`` by Newton
    iteration, true anomaly, argument of latitude (no harmonic corrections: the almanac has
    none), node longitude corrected for earth rotation,
    ``Omega = Omega0 + (Omega_dot - omega_e) tk - omega_e toa``. The velocity is the exact
    time derivative of that position (ECEF, i.e. rotating-frame velocity). The clock is
    ``dt_sv = af0 + af1 tk + F e sqrt(A) sin E`` (relativistic term included, no group delay:
    the almanac carries none).

    Parameters
    ----------
    almanac : Almanac
        S satellites.
    t_gps_s : float, array (M,) or array (S, M)
        GPS time (s since the GPS epoch): the same M epochs for all satellites, or one time per
        satellite and epoch (transmit times differ between satellites).

    Returns
    -------
    p_e : ndarray (S, M, 3)
        ECEF position, m (frame of the instant ``t_gps_s``).
    v_e : ndarray (S, M, 3)
        ECEF velocity, m/s.
    clk_s : ndarray (S, M)
        Satellite clock offset dt_sv, s (subtract from the satellite's time to get GPS time;
        a receiver adds ``c * clk_s`` to the pseudorange).
    clk_drift : ndarray (S, M)
        Its rate, s/s.
    """
    t = np.asarray(t_gps_s, dtype=float)
    S = almanac.n_sat
    if t.ndim == 0:
        t = t.reshape(1, 1)
    elif t.ndim == 1:
        t = t[None, :]
    elif t.ndim != 2 or t.shape[0] != S:
        raise ValueError(f"t_gps_s: shape {t.shape}; expected (), (M,) or ({S}, M)")
    if not np.all(np.isfinite(t)):
        raise ValueError("t_gps_s: non-finite time")
    col = lambda a: np.asarray(a, float)[:, None]  # noqa: E731
    e, sqrt_a = col(almanac.e), col(almanac.sqrt_a)
    a = sqrt_a**2
    n = np.sqrt(GM_EARTH / a**3)
    toa = col(almanac.toa_s)
    tk = t - col(almanac.toa_gps_s)  # (S, M) time from the reference epoch
    M = col(almanac.m0) + n * tk
    E = M.copy()
    for _ in range(_KEPLER_ITERATIONS):
        E = E - (E - e * np.sin(E) - M) / (1.0 - e * np.cos(E))
    sE, cE = np.sin(E), np.cos(E)
    one_m_ecE = 1.0 - e * cE
    sq = np.sqrt(1.0 - e * e)
    nu = np.arctan2(sq * sE, cE - e)
    u = nu + col(almanac.omega)
    r = a * one_m_ecE
    omega_dot_eff = col(almanac.omega_dot) - OMEGA_IE
    Om = col(almanac.omega0) + omega_dot_eff * tk - OMEGA_IE * toa
    inc = np.broadcast_to(col(almanac.i0), tk.shape)
    E_dot = n / one_m_ecE
    nu_dot = E_dot * sq / one_m_ecE
    r_dot = a * e * sE * E_dot
    cu, su = np.cos(u), np.sin(u)
    xp, yp = r * cu, r * su
    xp_dot = r_dot * cu - r * nu_dot * su
    yp_dot = r_dot * su + r * nu_dot * cu
    cO, sO = np.cos(Om), np.sin(Om)
    ci, si = np.cos(inc), np.sin(inc)
    p = np.empty(tk.shape + (3,))
    p[..., 0] = xp * cO - yp * ci * sO
    p[..., 1] = xp * sO + yp * ci * cO
    p[..., 2] = yp * si
    v = np.empty_like(p)
    v[..., 0] = xp_dot * cO - yp_dot * ci * sO - omega_dot_eff * p[..., 1]
    v[..., 1] = xp_dot * sO + yp_dot * ci * cO + omega_dot_eff * p[..., 0]
    v[..., 2] = yp_dot * si
    af0, af1 = col(almanac.af0), col(almanac.af1)
    clk = af0 + af1 * tk + F_RELATIVISTIC * e * sqrt_a * sE
    clk_drift = af1 + F_RELATIVISTIC * e * sqrt_a * cE * E_dot
    return p, v, clk, np.broadcast_to(clk_drift, tk.shape).copy()

