"""Flight → filter inputs, and filter outputs → files and figures of merit (shared by all cases).

What lives here is what the chief/deputy filter (:mod:`coopnav.estimation.chief`) and the
father/son filter share:

- the vehicle's IMU with its noise (``imu0/sensor.yaml``, Kalibr names) → :class:`ImuData`;
- the earth model of the flight's NED frame → :func:`environment`;
- the ground truth (simulation only) → :class:`Truth`, sampled with :meth:`Truth.at`;
- the GNSS fix of the antenna → :class:`GnssFixes` and its ``GnssPosition`` / ``GnssVelocity``
  measurements with the antenna lever arm;
- the magnetometer → ``MagHeading`` measurements (:func:`mag_headings`), tilt-compensated with
  the autopilot's roll and pitch;
- the initial state from the first fix and the AHRS/magnetometer attitude, with an honest
  covariance (:func:`initial_state`);
- the results CSV (atomic, deterministic; :func:`write_results_csv`), the error metrics after
  the convergence time (:func:`error_metrics`) and the JSON summary (:func:`summary_keys`).

Heavy imports (``filters.errorstate`` pulls scipy and filterpy) happen inside the functions
that need them, so ``coopnav --help`` stays fast.

Decisions documented here (see also ``docs/chief.md``):

- **Correlated sensor errors treated as white.** A filter that treats an error with correlation
  time ``τ`` sampled every ``Δt`` as white noise over-counts its information by
  ``(1 + ρ)/(1 − ρ)`` with ``ρ = exp(−Δt/τ)`` (the variance of the mean of correlated
  samples); :func:`correlation_inflation` gives that factor, and the measurement builders apply
  it to the variance, so that a magnetometer disturbance with τ = 60 s, say, does not make the
  filter believe in a heading it cannot have.
- **Magnetometer heading.** The 3-axis field is tilt-compensated with the AHRS roll and pitch
  (the autopilot's, as on a real UAV: the filter's own attitude is not known when the
  measurements are built), its azimuth turned into true heading with the declination of the
  field model ``earth_field_n`` of ``mag0/sensor.yaml``. Its σ combines the white field noise,
  the tilt error of the AHRS (through the inclination) and the disturbance (σ and τ of
  :class:`MagConfig`), the last inflated as above.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

__all__ = [
    "ImuData",
    "Truth",
    "GnssFixes",
    "MagConfig",
    "InitConfig",
    "load_imu",
    "environment",
    "load_truth",
    "load_gnss_fixes",
    "gnss_measurements",
    "ahrs_attitude",
    "mag_headings",
    "initial_state",
    "correlation_inflation",
    "wrap_pi",
    "output_times",
    "write_results_csv",
    "results_columns",
    "error_metrics",
    "summary_keys",
    "Stopwatch",
]

SUMMARY_KEYS = (
    "heading_rmse_deg",
    "roll_rmse_deg",
    "pitch_rmse_deg",
    "heading_max_deg",
    "pos_rmse_m",
    "nees_mean",
    "nees_in_95_pct",
    "los_used",
    "los_rejected",
    "converge_s",
    "runtime_s",
    "realtime_factor",
)


def summary_keys() -> tuple[str, ...]:
    """The figure-of-merit keys every ``coopnav estimate`` summary carries (README, stable)."""
    return SUMMARY_KEYS


def wrap_pi(a):
    """Wrap angles to ``[-π, π)``, rad (any shape)."""
    return (np.asarray(a, dtype=float) + np.pi) % (2.0 * np.pi) - np.pi


def correlation_inflation(dt: float, tau: float | None) -> float:
    """Variance factor that makes an error of correlation time ``tau`` safe to treat as white.

    ``(1 + ρ)/(1 − ρ)`` with ``ρ = exp(−dt/τ)``: the ratio of the variance of the mean of ``N``
    samples of a first-order Gauss–Markov error to that of ``N`` independent samples, for large
    ``N``. ``tau`` None or 0 → 1 (white).

    Parameters
    ----------
    dt : float
        Sampling interval of the measurements, s (> 0).
    tau : float or None
        Correlation time of the error, s.

    Returns
    -------
    float
        ≥ 1.
    """
    if not (math.isfinite(dt) and dt > 0.0):
        raise ValueError(f"dt: must be > 0 s, got {dt!r}")
    if tau is None or tau == 0.0:
        return 1.0
    if not (math.isfinite(tau) and tau > 0.0):
        raise ValueError(f"tau: must be >= 0 s or None, got {tau!r}")
    rho = math.exp(-dt / tau)
    return (1.0 + rho) / (1.0 - rho)


class Stopwatch:
    """Wall-clock and CPU time of a block (``with Stopwatch() as sw: ...; sw.wall``)."""

    def __enter__(self) -> Stopwatch:
        self._w0, self._c0 = time.perf_counter(), time.process_time()
        self.wall = self.cpu = 0.0
        return self

    def __exit__(self, *exc) -> None:
        self.wall = time.perf_counter() - self._w0
        self.cpu = time.process_time() - self._c0


# ------------------------------------------------------------------------------------- IMU


@dataclass(frozen=True, eq=False)
class ImuData:
    """A vehicle's IMU in body axes.

    Attributes
    ----------
    t_ns : ndarray (N,) int64
        Sample stamps, ns.
    t : ndarray (N,)
        Same in s.
    w_b, f_b : ndarray (N, 3)
        Raw gyro (rad/s) and accelerometer (m/s²) samples, rotated into body axes.
    noise : filters.errorstate.ImuNoise
        From ``imu0/sensor.yaml``.
    gyro_bias_sigma, accel_bias_sigma : float
        Turn-on bias 1σ (sensor.yaml, or the MEMS defaults 3.5e-3 rad/s and 0.05 m/s²).
    rate_hz : float
    """

    t_ns: np.ndarray
    t: np.ndarray
    w_b: np.ndarray
    f_b: np.ndarray
    noise: object
    gyro_bias_sigma: float
    accel_bias_sigma: float
    rate_hz: float

    @property
    def duration_s(self) -> float:
        return float(self.t[-1] - self.t[0])

    def gyro_at(self, t: float) -> np.ndarray:
        """Raw gyro sample at ``t`` (linear interpolation), rad/s, shape (3,)."""
        i = int(np.clip(np.searchsorted(self.t, t), 1, self.t.size - 1))
        t0, t1 = self.t[i - 1], self.t[i]
        r = min(max((t - t0) / (t1 - t0), 0.0), 1.0)
        return self.w_b[i - 1] + r * (self.w_b[i] - self.w_b[i - 1])


def load_imu(flight, vehicle: str, sensor: str = "imu0") -> ImuData:
    """Read a vehicle's IMU and its noise.

    The body origin is the IMU (``filters``' contract), so a ``T_BS`` with a translation is
    rejected; a rotation is applied to the samples.

    Parameters
    ----------
    flight : coopnav.io.Flight
    vehicle : str
    sensor : str

    Returns
    -------
    ImuData

    Raises
    ------
    ValueError
        Missing or bad noise keys, a translated IMU, fewer than 2 samples.
    """
    from filters.errorstate import ImuNoise

    y = flight.sensor_yaml(vehicle, sensor)
    where = f"{vehicle}/{sensor}/sensor.yaml"
    try:
        noise = ImuNoise.from_kalibr(y)
    except ValueError as exc:
        raise ValueError(f"{where}: {exc}") from None
    T = np.asarray(y["T_BS"], dtype=float)
    if np.linalg.norm(T[:3, 3]) > 1e-9:
        raise ValueError(f"{where}: field 'T_BS': the IMU must be the body origin (translation "
                         f"{T[:3, 3].tolist()} m is not supported)")
    C_bs = T[:3, :3]
    tab = flight.table(vehicle, sensor)
    if tab["t_ns"].size < 2:
        raise ValueError(f"{vehicle}/{sensor}/data.csv: fewer than 2 samples")
    w = np.column_stack([tab["w_x"], tab["w_y"], tab["w_z"]])
    f = np.column_stack([tab["a_x"], tab["a_y"], tab["a_z"]])
    if np.max(np.abs(C_bs - np.eye(3))) > 1e-12:
        w, f = w @ C_bs.T, f @ C_bs.T
    t_ns = np.array(tab["t_ns"], dtype=np.int64)
    return ImuData(
        t_ns=t_ns, t=t_ns * 1e-9, w_b=w, f_b=f, noise=noise,
        gyro_bias_sigma=float(y.get("gyroscope_turn_on_bias_sigma", 3.5e-3)),
        accel_bias_sigma=float(y.get("accelerometer_turn_on_bias_sigma", 0.05)),
        rate_hz=float(y["rate_hz"]),
    )


def environment(flight):
    """Earth model and ECEF placement of the flight's NED frame.

    Returns
    -------
    env : filters.ins.Environment
        ``g_n`` = normal gravity at the origin, ``w_ie_n`` = earth rate there.
    ecef : filters.models.pseudorange.EcefOrigin
    """
    from coopnav.geodesy import earth_rate_n, gravity_n
    from filters.ins import Environment
    from filters.models.pseudorange import EcefOrigin

    o = flight.meta.origin
    return (Environment(g_n=gravity_n(o), w_ie_n=earth_rate_n(o)),
            EcefOrigin(C_en=o.C_en, p_e0=o.p_e))


# ------------------------------------------------------------------------------- truth


@dataclass(frozen=True, eq=False)
class Truth:
    """Ground truth of a vehicle (``groundtruth/data.csv``).

    Attributes
    ----------
    t_ns : (N,) int64;  t : (N,) s;  p_n, v_n : (N, 3);  q_nb : (N, 4);  b_g, b_a : (N, 3).
    """

    t_ns: np.ndarray
    t: np.ndarray
    p_n: np.ndarray
    v_n: np.ndarray
    q_nb: np.ndarray
    b_g: np.ndarray
    b_a: np.ndarray

    def at(self, t_ns: np.ndarray) -> dict[str, np.ndarray]:
        """Truth at integer-ns times: exact rows where the stamps match, else interpolated
        (linear; attitude by normalised quaternion interpolation, exact to 1e-9 rad at 100 Hz).

        Returns
        -------
        dict with ``p_n, v_n, q_nb, b_g, b_a`` (M, ·).
        """
        t_ns = np.asarray(t_ns, dtype=np.int64)
        if t_ns.size and (t_ns.min() < self.t_ns[0] or t_ns.max() > self.t_ns[-1]):
            raise ValueError("t_ns: outside the ground truth's time span")
        i = np.searchsorted(self.t_ns, t_ns)
        i = np.clip(i, 0, self.t_ns.size - 1)
        exact = self.t_ns[i] == t_ns
        if np.all(exact):
            return {k: getattr(self, k)[i] for k in ("p_n", "v_n", "q_nb", "b_g", "b_a")}
        t = t_ns * 1e-9
        j = np.clip(np.searchsorted(self.t, t), 1, self.t.size - 1)
        r = ((t - self.t[j - 1]) / (self.t[j] - self.t[j - 1]))[:, None]
        out = {}
        for k in ("p_n", "v_n", "b_g", "b_a"):
            a = getattr(self, k)
            out[k] = a[j - 1] + r * (a[j] - a[j - 1])
        q0, q1 = self.q_nb[j - 1], self.q_nb[j]
        q1 = np.where(np.sum(q0 * q1, axis=1, keepdims=True) < 0.0, -q1, q1)
        q = q0 + r * (q1 - q0)
        out["q_nb"] = q / np.linalg.norm(q, axis=1, keepdims=True)
        return out


def load_truth(flight, vehicle: str) -> Truth | None:
    """The vehicle's ground truth, or None when the flight has none (a real flight)."""
    path = flight.root / vehicle / "groundtruth" / "data.csv"
    if not path.is_file():
        return None
    g = flight.table(vehicle, "groundtruth")

    def cols(*names):
        return np.column_stack([g[n] for n in names])

    t_ns = np.array(g["t_ns"], dtype=np.int64)
    return Truth(t_ns=t_ns, t=t_ns * 1e-9, p_n=cols("p_x", "p_y", "p_z"),
                 v_n=cols("v_x", "v_y", "v_z"), q_nb=cols("q_w", "q_x", "q_y", "q_z"),
                 b_g=cols("bw_x", "bw_y", "bw_z"), b_a=cols("ba_x", "ba_y", "ba_z"))


# -------------------------------------------------------------------------------- GNSS


@dataclass(frozen=True, eq=False)
class GnssFixes:
    """A receiver's fixes in the flight's NED frame.

    Attributes
    ----------
    t_ns : (K,) int64;  t : (K,) s
    p_n : (K, 3)
        Antenna position, m.
    v_n : (K, 3)
        Antenna velocity, m/s.
    sigma_p : (K, 3)
        Reported 1σ N, E, D, m.
    sigma_v : (K,)
        Reported 1σ speed error, m/s (applied per axis).
    lat_deg, lon_deg : (K,)
        Geodetic position (for the local-vertical rotation of relative positions).
    lever_arm_b : (3,)
        Antenna in body axes (``antenna_lever_arm_b``), m.
    num_sv : (K,) int
    """

    t_ns: np.ndarray
    t: np.ndarray
    p_n: np.ndarray
    v_n: np.ndarray
    sigma_p: np.ndarray
    sigma_v: np.ndarray
    lat_deg: np.ndarray
    lon_deg: np.ndarray
    lever_arm_b: np.ndarray
    num_sv: np.ndarray

    def subset(self, keep: np.ndarray) -> GnssFixes:
        """The fixes where ``keep`` (K,) bool is true (the lever arm is the receiver's)."""
        keep = np.asarray(keep, dtype=bool)
        return replace(self, t_ns=self.t_ns[keep], t=self.t[keep], p_n=self.p_n[keep], v_n=self.v_n[keep],
                       sigma_p=self.sigma_p[keep], sigma_v=self.sigma_v[keep], lat_deg=self.lat_deg[keep],
                       lon_deg=self.lon_deg[keep], num_sv=self.num_sv[keep])

    def velocity_at_epochs(self, t_ns: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Velocity at exactly these stamps: ``(v_n (M, 3) with NaN rows, found (M,) bool)``."""
        t_ns = np.asarray(t_ns, dtype=np.int64)
        i = np.clip(np.searchsorted(self.t_ns, t_ns), 0, self.t_ns.size - 1)
        found = self.t_ns[i] == t_ns
        v = np.where(found[:, None], self.v_n[i], np.nan)
        return v, found


def load_gnss_fixes(flight, vehicle: str, sensor: str = "gnss0") -> GnssFixes:
    """Read ``<vehicle>/<sensor>/fix.csv`` into the flight's NED frame.

    Rows with fewer than 4 satellites or a zero reported σ are dropped (a receiver without a
    3-D fix, or a row that would claim infinite confidence).
    """
    from coopnav.geodesy import geodetic_to_ned

    y = flight.sensor_yaml(vehicle, sensor)
    fx = flight.table(vehicle, f"{sensor}/fix")
    ok = (fx["num_sv"] >= 4) & (fx["sigma_n"] > 0) & (fx["sigma_e"] > 0) & (fx["sigma_d"] > 0) \
        & (fx["sigma_vel"] > 0)
    p_n = geodetic_to_ned(fx["lat_deg"][ok], fx["lon_deg"][ok], fx["h"][ok], flight.meta.origin)
    t_ns = np.array(fx["t_ns"][ok], dtype=np.int64)
    return GnssFixes(
        t_ns=t_ns, t=t_ns * 1e-9, p_n=np.atleast_2d(p_n),
        v_n=np.column_stack([fx["v_n"][ok], fx["v_e"][ok], fx["v_d"][ok]]),
        sigma_p=np.column_stack([fx["sigma_n"][ok], fx["sigma_e"][ok], fx["sigma_d"][ok]]),
        sigma_v=np.array(fx["sigma_vel"][ok], dtype=float),
        lat_deg=np.array(fx["lat_deg"][ok]), lon_deg=np.array(fx["lon_deg"][ok]),
        lever_arm_b=np.array(y["antenna_lever_arm_b"], dtype=float),
        num_sv=np.array(fx["num_sv"][ok]),
    )


def gnss_measurements(fixes: GnssFixes, *, position: bool = True, velocity: bool = True,
                      pos_scale: float = 1.0, vel_scale: float = 1.0) -> list:
    """``GnssPosition`` / ``GnssVelocity`` measurements of the antenna (with its lever arm).

    Parameters
    ----------
    fixes : GnssFixes
    position, velocity : bool
        Which to make.
    pos_scale, vel_scale : float
        Factors on the reported σ (≥ 1 to account for correlated errors; 1 = as reported).

    Returns
    -------
    list of filters.measurements.GnssPosition / GnssVelocity, in time order (position first
    at equal times).
    """
    from filters.measurements import GnssPosition, GnssVelocity

    for name, s in (("pos_scale", pos_scale), ("vel_scale", vel_scale)):
        if not (math.isfinite(s) and s > 0.0):
            raise ValueError(f"{name}: must be > 0, got {s!r}")
    out = []
    r = fixes.lever_arm_b
    for k in range(fixes.t.size):
        t = float(fixes.t[k])
        if position:
            out.append(GnssPosition(t=t, p_n=fixes.p_n[k],
                                    R=np.diag((pos_scale * fixes.sigma_p[k]) ** 2), lever_arm_b=r))
        if velocity:
            out.append(GnssVelocity(t=t, v_n=fixes.v_n[k],
                                    R=np.eye(3) * (vel_scale * fixes.sigma_v[k]) ** 2, lever_arm_b=r))
    return out


# --------------------------------------------------------------------------- attitude aids


def ahrs_attitude(flight, vehicle: str, sensor: str = "ahrs0"):
    """The autopilot's attitude: ``(t (N,) s, C_nb (N, 3, 3), sigma_tilt, sigma_yaw)`` or None.

    ``sigma_tilt`` / ``sigma_yaw`` (rad) come from its sensor.yaml when it has one and the
    keys, else the conservative 2° / 30°.
    """
    from filters import so3

    v = flight.vehicle(vehicle)
    if sensor not in v.sensors:
        return None
    a = flight.table(vehicle, sensor)
    q = np.column_stack([a["q_w"], a["q_x"], a["q_y"], a["q_z"]])
    sig_tilt, sig_yaw = math.radians(2.0), math.radians(30.0)
    if (flight.root / vehicle / sensor / "sensor.yaml").is_file():
        y = flight.sensor_yaml(vehicle, sensor)
        sig_tilt = float(y.get("roll_pitch_noise_std", sig_tilt))
        sig_yaw = float(y.get("yaw_noise_std", sig_yaw))
    return np.array(a["t_ns"], dtype=np.int64) * 1e-9, so3.quat_to_dcm(q), sig_tilt, sig_yaw


@dataclass(frozen=True)
class MagConfig:
    """How magnetometer samples become heading measurements.

    Attributes
    ----------
    rate_hz : float
        Heading measurements per second (one field sample each, the nearest to the grid).
    disturbance_sigma_deg : float
        1σ of the slowly varying heading error of a calibrated UAV magnetometer (motor
        currents, structures): 3–5° is typical; 4° default.
    disturbance_tau_s : float
        Its correlation time, s (inflation of :func:`correlation_inflation`).
    declination_deg : float or None
        Override of the declination; None → from ``earth_field_n`` of ``mag0/sensor.yaml``.
    """

    rate_hz: float = 1.0
    disturbance_sigma_deg: float = 4.0
    disturbance_tau_s: float = 60.0
    declination_deg: float | None = None

    def __post_init__(self) -> None:
        if not (math.isfinite(self.rate_hz) and 0.0 < self.rate_hz <= 1000.0):
            raise ValueError(f"mag.rate_hz: must be in (0, 1000] Hz, got {self.rate_hz!r}")
        if not (math.isfinite(self.disturbance_sigma_deg) and 0.0 <= self.disturbance_sigma_deg < 90.0):
            raise ValueError(f"mag.disturbance_sigma_deg: must be in [0, 90), got "
                             f"{self.disturbance_sigma_deg!r}")
        if not (math.isfinite(self.disturbance_tau_s) and self.disturbance_tau_s >= 0.0):
            raise ValueError(f"mag.disturbance_tau_s: must be >= 0 s, got {self.disturbance_tau_s!r}")


def mag_headings(flight, vehicle: str, config: MagConfig = MagConfig(), sensor: str = "mag0",
                 ahrs=None) -> list:
    """True-heading measurements from the magnetometer.

    Each is the azimuth of the field sample, tilt-compensated with the AHRS roll and pitch at
    that time (accelerometer levelling when there is no AHRS would be worse in turns, so an
    AHRS is required), plus the declination.

    Parameters
    ----------
    flight : coopnav.io.Flight
    vehicle : str
    config : MagConfig
    sensor : str
    ahrs : tuple, optional
        The output of :func:`ahrs_attitude` (read when not given).

    Returns
    -------
    list of filters.measurements.MagHeading

    Raises
    ------
    ValueError
        No AHRS, or no declination (no ``earth_field_n`` and no override).
    """
    from filters import so3
    from filters.measurements import MagHeading

    y = flight.sensor_yaml(vehicle, sensor)
    where = f"{vehicle}/{sensor}/sensor.yaml"
    if config.declination_deg is not None:
        dec = math.radians(config.declination_deg)
        m_h_norm = None
        incl = math.radians(60.0)
    elif "earth_field_n" in y:
        m_n = np.asarray(y["earth_field_n"], dtype=float)
        if m_n.shape != (3,) or not np.all(np.isfinite(m_n)) or np.linalg.norm(m_n) > 1e-3:
            raise ValueError(f"{where}: field 'earth_field_n': expected 3 values in T")
        dec = math.atan2(m_n[1], m_n[0])
        m_h_norm = float(np.hypot(m_n[0], m_n[1]))
        incl = math.atan2(m_n[2], m_h_norm)
    else:
        raise ValueError(f"{where}: no 'earth_field_n' (field model) to take the declination "
                         "from; give MagConfig.declination_deg")
    if ahrs is None:
        ahrs = ahrs_attitude(flight, vehicle)
    if ahrs is None:
        raise ValueError(f"vehicle {vehicle!r}: magnetometer heading needs the AHRS roll/pitch "
                         "(no ahrs0)")
    t_a, C_a, sig_tilt, _ = ahrs
    tab = flight.table(vehicle, sensor)
    t = np.array(tab["t_ns"], dtype=np.int64) * 1e-9
    m_b = np.column_stack([tab["m_x"], tab["m_y"], tab["m_z"]])
    # one sample per 1/rate: the sample nearest to each grid time
    grid = np.arange(t[0], t[-1] + 1e-9, 1.0 / config.rate_hz)
    idx = np.unique(np.clip(np.searchsorted(t, grid), 0, t.size - 1))
    t, m_b = t[idx], m_b[idx]
    j = np.clip(np.searchsorted(t_a, t), 0, t_a.size - 1)
    eul = so3.dcm_to_euler(C_a[j])
    C_lb = so3.euler_to_dcm(eul[:, 0], eul[:, 1], np.zeros(t.size))  # level frame ← body
    m_l = np.einsum("nij,nj->ni", C_lb, m_b)
    yaw = wrap_pi(-np.arctan2(m_l[:, 1], m_l[:, 0]) + dec)
    h = np.hypot(m_l[:, 0], m_l[:, 1]) if m_h_norm is None else np.full(t.size, m_h_norm)
    noise = float(y["noise_std"]) + float(y.get("bias_sigma", 0.0))
    var_white = (noise / np.maximum(h, 1e-9)) ** 2
    # a tilt error δ tilts the vertical field into the horizontal: ≈ δ·tan(inclination)
    var_tilt = (sig_tilt * math.tan(abs(incl))) ** 2
    k = correlation_inflation(1.0 / config.rate_hz, config.disturbance_tau_s)
    var_dist = math.radians(config.disturbance_sigma_deg) ** 2 * k
    sig = np.sqrt(var_white + var_tilt + var_dist)
    sig = np.minimum(sig, math.pi)
    return [MagHeading(t=float(tk), yaw=float(yk), sigma=float(sk)) for tk, yk, sk in zip(t, yaw, sig)]


# ---------------------------------------------------------------------------- initialisation


@dataclass(frozen=True)
class InitConfig:
    """Initialisation choices (defaults: first fix + AHRS attitude with its own σ's).

    Attributes
    ----------
    yaw_deg : float or None
        Override of the initial heading, deg (a known heading, or a test of convergence from
        a chosen error); None → AHRS heading.
    yaw_sigma_deg, tilt_sigma_deg : float or None
        Overrides of the initial 1σ, deg; None → the AHRS sensor.yaml values (tilt floor
        0.5°, heading floor 10°: an AHRS's own figures are often optimistic).
    vel_sigma_scale : float
        Factor on the fix's reported velocity σ.
    """

    yaw_deg: float | None = None
    yaw_sigma_deg: float | None = None
    tilt_sigma_deg: float | None = None
    vel_sigma_scale: float = 2.0


def initial_state(imu: ImuData, fixes: GnssFixes, ahrs, config: InitConfig = InitConfig(),
                  layout=None, extra_sigma: Mapping[str, float] | None = None):
    """Initial nominal state and covariance at the first fix.

    Position and velocity from the first fix (antenna → IMU through the AHRS attitude),
    roll, pitch and heading from the AHRS at that time (or accelerometer levelling and the
    ``yaw_deg`` override when there is no AHRS), biases zero with the sensor's turn-on σ.

    Parameters
    ----------
    imu : ImuData
    fixes : GnssFixes
    ahrs : tuple or None
        :func:`ahrs_attitude` output.
    config : InitConfig
    layout : filters.errorstate.StateLayout, optional
        Default: the 15 navigation states.
    extra_sigma : mapping, optional
        1σ of layout extras (``clock_bias`` m, ``clock_drift`` m/s); required for each extra.

    Returns
    -------
    state0 : filters.ins.NavState
    P0 : ndarray (n, n)
    t0 : float
        s (the first fix at or after the first IMU sample).
    """
    from filters import so3
    from filters.errorstate import StateLayout
    from filters.ins import NavState

    layout = layout if layout is not None else StateLayout()
    k0 = int(np.searchsorted(fixes.t, imu.t[0] - 1e-9))
    if k0 >= fixes.t.size:
        raise ValueError("gnss0/fix.csv: no fix within the IMU's time span")
    t0 = float(fixes.t[k0])
    if ahrs is not None:
        t_a, C_a, sig_tilt, sig_yaw = ahrs
        j = int(np.clip(np.searchsorted(t_a, t0), 0, t_a.size - 1))
        roll, pitch, yaw = so3.dcm_to_euler(C_a[j])
        sig_tilt = max(sig_tilt, math.radians(0.5))
        sig_yaw = max(sig_yaw, math.radians(10.0))
    else:
        i = int(np.searchsorted(imu.t, t0))
        f = imu.f_b[i:i + max(1, int(imu.rate_hz // 2))].mean(axis=0)
        roll, pitch = math.atan2(-f[1], -f[2]), math.atan2(f[0], math.hypot(f[1], f[2]))
        yaw, sig_tilt, sig_yaw = 0.0, math.radians(3.0), math.pi / 2
        if config.yaw_deg is None:
            raise ValueError("initial heading: no AHRS; give InitConfig.yaw_deg")
    if config.yaw_deg is not None:
        yaw = math.radians(config.yaw_deg)
    if config.yaw_sigma_deg is not None:
        sig_yaw = math.radians(config.yaw_sigma_deg)
    if config.tilt_sigma_deg is not None:
        sig_tilt = math.radians(config.tilt_sigma_deg)
    C_nb = so3.euler_to_dcm(roll, pitch, yaw)
    p0 = fixes.p_n[k0] - C_nb @ fixes.lever_arm_b
    state0 = NavState.from_dcm(p_n=p0, v_n=fixes.v_n[k0], C_nb=C_nb)
    sig = np.zeros(layout.dim)
    # the lever arm through the attitude error adds |r|·σ_att to the position σ
    lever_pos = float(np.linalg.norm(fixes.lever_arm_b)) * max(sig_tilt, sig_yaw)
    sig[layout.p] = np.hypot(fixes.sigma_p[k0], lever_pos)
    sig[layout.v] = config.vel_sigma_scale * fixes.sigma_v[k0]
    sig[layout.att] = (sig_tilt, sig_tilt, sig_yaw)  # δθ_n: N, E tilt, D heading
    sig[layout.bg] = imu.gyro_bias_sigma
    sig[layout.ba] = imu.accel_bias_sigma
    for name in layout.extras:
        if extra_sigma is None or name not in extra_sigma:
            raise ValueError(f"extra_sigma: initial 1σ of {name!r} required")
        sig[layout.index(name)] = float(extra_sigma[name])
    if np.any(sig <= 0.0):
        raise ValueError("initial covariance: every 1σ must be > 0")
    return state0, np.diag(sig**2), t0


# ------------------------------------------------------------------------------- outputs


def output_times(imu: ImuData, t0: float, rate_hz: float) -> np.ndarray:
    """Output stamps (int64 ns) on the IMU grid, every ``round(imu_rate/rate)`` samples from
    ``t0`` to the last sample, so that the truth is looked up, not interpolated."""
    if not (math.isfinite(rate_hz) and rate_hz > 0.0):
        raise ValueError(f"output_rate_hz: must be > 0, got {rate_hz!r}")
    step = max(1, int(round(imu.rate_hz / rate_hz)))
    i0 = int(np.searchsorted(imu.t, t0 - 1e-9))
    return imu.t_ns[i0::step].copy()


def results_columns(layout) -> list[tuple[str, str, str]]:
    """``(key, header, printf format)`` of the results CSV for a layout."""
    cols = [("t_ns", "#timestamp [ns]", "%d")]
    cols += [(f"p_{a}", f"p_{a.upper()} [m]", "%.4f") for a in ("n", "e", "d")]
    cols += [(f"v_{a}", f"v_{a.upper()} [m s^-1]", "%.5f") for a in ("n", "e", "d")]
    cols += [(f"q_{a}", f"q_NB_{a} []", "%.9f") for a in ("w", "x", "y", "z")]
    cols += [(k, f"{k} [rad]", "%.9f") for k in ("roll", "pitch", "yaw")]
    cols += [(f"bg_{a}", f"b_g_{a} [rad s^-1]", "%.9g") for a in ("x", "y", "z")]
    cols += [(f"ba_{a}", f"b_a_{a} [m s^-2]", "%.9g") for a in ("x", "y", "z")]
    if layout.has_clock:
        cols += [("clock_bias", "clock_bias [m]", "%.4f"), ("clock_drift", "clock_drift [m s^-1]", "%.5f")]
    units = {"p": "m", "v": "m s^-1", "att": "rad", "bg": "rad s^-1", "ba": "m s^-2"}
    for blk, axes in (("p", "NED"), ("v", "NED"), ("att", "NED"), ("bg", "xyz"), ("ba", "xyz")):
        for a in axes:
            cols.append((f"sigma_{blk}_{a.lower()}", f"sigma_{blk}_{a} [{units[blk]}]", "%.6g"))
    if layout.has_clock:
        cols += [("sigma_clock_bias", "sigma_clock_bias [m]", "%.6g"),
                 ("sigma_clock_drift", "sigma_clock_drift [m s^-1]", "%.6g")]
    # the Gauss–Markov blocks (the son's father/baro/magnetometer/pseudorange biases): the
    # nominal value, then its 1σ, named as StateLayout.labels()
    for label, unit in _block_labels(layout):
        cols += [(label, f"{label} [{unit}]", "%.6g"), (f"sigma_{label}", f"sigma_{label} [{unit}]", "%.6g")]
    return cols


def _block_labels(layout) -> list[tuple[str, str]]:
    """``(label, unit)`` of every Gauss–Markov state in layout order (labels as
    :meth:`filters.errorstate.StateLayout.labels`)."""
    return [(b.name if b.size == 1 else f"{b.name}_{k}", b.unit) for b in layout.blocks for k in range(b.size)]


def write_results_csv(path, t_ns: np.ndarray, est, layout) -> Path:
    """Write estimates and their 1σ as a CSV (dataset-style header, atomic, deterministic).

    Parameters
    ----------
    path : path-like
    t_ns : (M,) int64
        Output stamps.
    est : filters.errorstate.Estimates
        Estimates at those times (``est.t`` = ``t_ns``·1e-9).
    layout : filters.errorstate.StateLayout

    Returns
    -------
    Path

    Notes
    -----
    ``sigma_att_*`` are the 1σ of the attitude error ``δθ_n`` (a rotation vector in NED,
    rad): N and E are the tilt, D the heading to first order.
    """
    from coopnav.io.csvio import atomic_write_bytes
    from filters import so3

    t_ns = np.asarray(t_ns, dtype=np.int64)
    if t_ns.shape != est.t.shape:
        raise ValueError(f"t_ns: shape {t_ns.shape} does not match the estimates {est.t.shape}")
    sig = est.sigma
    eul = so3.quat_to_euler(est.q_nb)
    data: dict[str, np.ndarray] = {"t_ns": t_ns}
    for i, a in enumerate("ned"):
        data[f"p_{a}"] = est.p_n[:, i]
        data[f"v_{a}"] = est.v_n[:, i]
    for i, a in enumerate("wxyz"):
        data[f"q_{a}"] = est.q_nb[:, i]
    for i, k in enumerate(("roll", "pitch", "yaw")):
        data[k] = eul[:, i]
    for i, a in enumerate("xyz"):
        data[f"bg_{a}"] = est.b_g[:, i]
        data[f"ba_{a}"] = est.b_a[:, i]
    if layout.has_clock:
        data["clock_bias"], data["clock_drift"] = est.clock[:, 0], est.clock[:, 1]
    for blk, sl, axes in (("p", layout.p, "ned"), ("v", layout.v, "ned"), ("att", layout.att, "ned"),
                          ("bg", layout.bg, "xyz"), ("ba", layout.ba, "xyz")):
        for j, a in enumerate(axes):
            data[f"sigma_{blk}_{a}"] = sig[:, sl.start + j]
    if layout.has_clock:
        data["sigma_clock_bias"] = sig[:, layout.index("clock_bias")]
        data["sigma_clock_drift"] = sig[:, layout.index("clock_drift")]
    labels = _block_labels(layout)
    if labels and est.blocks is None:
        raise ValueError("est: the layout has Gauss–Markov blocks but the estimates do not record them")
    for j, (label, _) in enumerate(labels):
        data[label] = est.blocks[:, j]
        data[f"sigma_{label}"] = sig[:, layout.blocks_start + j]
    cols = results_columns(layout)
    header = ",".join(h for _, h, _ in cols)
    fmt = ",".join(f for _, _, f in cols)
    arrays = [data[k] for k, _, _ in cols]
    rows = "\n".join(fmt % row for row in zip(*(a.tolist() for a in arrays)))
    text = header + "\n" + (rows + "\n" if rows else "")
    return atomic_write_bytes(path, text.encode("utf-8"))


def error_metrics(t_ns: np.ndarray, est, truth: Truth | None, layout, converge_s: float,
                  nees_prob: float = 0.95) -> dict:
    """Errors of the estimates against the truth after ``converge_s``.

    Attitude errors are Euler-angle differences (wrapped) for the RMSE/max figures; the NEES
    is on the 3-D attitude error ``δθ_n = log(C_true Ĉᵀ)`` with the filter's attitude block
    (χ²(3) when consistent), evaluated at the output epochs after ``converge_s``;
    ``nees_in_95_pct`` is the share (percent) of those epochs inside the two-sided single-run
    95 % band. ``nees_pos_mean`` is the same for the position error (χ²(3)).

    Parameters
    ----------
    t_ns : (M,) int64
    est : filters.errorstate.Estimates
    truth : Truth or None
        None → every figure is NaN (a real flight).
    layout : filters.errorstate.StateLayout
    converge_s : float
        s after the first output.

    Returns
    -------
    dict
        ``heading_rmse_deg, roll_rmse_deg, pitch_rmse_deg, heading_max_deg, roll_max_deg,
        pitch_max_deg, pos_rmse_m, vel_rmse_mps, nees_mean, nees_in_95_pct, nees_pos_mean,
        n_epochs`` and the arrays under ``"series"`` (t, errors, nees) for plots.
    """
    from filters import so3
    from filters.consistency import chi2_bounds, nees

    nan = float("nan")
    keys = ("heading_rmse_deg", "roll_rmse_deg", "pitch_rmse_deg", "heading_max_deg", "roll_max_deg",
            "pitch_max_deg", "pos_rmse_m", "vel_rmse_mps", "nees_mean", "nees_in_95_pct", "nees_pos_mean")
    if not (math.isfinite(converge_s) and converge_s >= 0.0):
        raise ValueError(f"converge_s: must be >= 0 s, got {converge_s!r}")
    if truth is None:
        return {**dict.fromkeys(keys, nan), "n_epochs": 0, "series": None}
    tr = truth.at(t_ns)
    C_t = so3.quat_to_dcm(tr["q_nb"])
    C_e = so3.quat_to_dcm(est.q_nb)
    e_eul = wrap_pi(so3.dcm_to_euler(C_e) - so3.dcm_to_euler(C_t))
    dtheta = so3.log(np.einsum("nij,nkj->nik", C_t, C_e))
    P_att = est.P[:, layout.att, layout.att]
    P_pos = est.P[:, layout.p, layout.p]
    e_pos = tr["p_n"] - est.p_n
    e_vel = tr["v_n"] - est.v_n
    nees_att = nees(dtheta, P_att)
    nees_pos = nees(e_pos, P_pos)
    t = t_ns * 1e-9
    m = t >= t[0] + converge_s - 1e-9
    lo, hi = chi2_bounds(3, 1, nees_prob)
    series = {"t": t, "err_euler": e_eul, "dtheta": dtheta, "sigma_att": np.sqrt(np.diagonal(P_att, axis1=1, axis2=2)),
              "nees_att": nees_att, "nees_pos": nees_pos, "e_pos": e_pos}
    if not np.any(m):
        return {**dict.fromkeys(keys, nan), "n_epochs": 0, "series": series}

    def rms(x):
        return float(np.sqrt(np.mean(x[m] ** 2)))

    d = np.degrees(e_eul)
    return {
        "heading_rmse_deg": rms(d[:, 2]),
        "roll_rmse_deg": rms(d[:, 0]),
        "pitch_rmse_deg": rms(d[:, 1]),
        "heading_max_deg": float(np.max(np.abs(d[m, 2]))),
        "roll_max_deg": float(np.max(np.abs(d[m, 0]))),
        "pitch_max_deg": float(np.max(np.abs(d[m, 1]))),
        "pos_rmse_m": float(np.sqrt(np.mean(np.sum(e_pos[m] ** 2, axis=1)))),
        "vel_rmse_mps": float(np.sqrt(np.mean(np.sum(e_vel[m] ** 2, axis=1)))),
        "nees_mean": float(np.mean(nees_att[m])),
        "nees_in_95_pct": 100.0 * float(np.mean((nees_att[m] >= lo) & (nees_att[m] <= hi))),
        "nees_pos_mean": float(np.mean(nees_pos[m])),
        "n_epochs": int(np.sum(m)),
        "series": series,
    }

