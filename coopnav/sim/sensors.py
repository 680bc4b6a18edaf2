"""Sensor models of the simulator: IMU, magnetometer, barometer, autopilot attitude (AHRS),
camera timing and mount, and the inter-vehicle data link.

Each model is a frozen parameter dataclass plus a pure function ``simulate_*(params, truth,
rng) -> outputs``; truth comes in as a :class:`coopnav.sim.trajectory.TrajectorySample`.
All parameters are SI; their defaults are those of low-cost UAV hardware, with sources given
in each class docstring. Every random draw comes from the ``numpy.random.Generator`` passed in.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from filters import so3

from .trajectory import TrajectorySample, smooth_random

__all__ = [
    "ImuParams",
    "ImuOutput",
    "simulate_imu",
    "MagParams",
    "simulate_mag",
    "BaroParams",
    "simulate_baro",
    "AhrsParams",
    "simulate_ahrs",
    "tilt_transients",
    "CameraTiming",
    "camera_times",
    "mount_misalignment",
    "LinkParams",
    "simulate_link",
    "gauss_markov",
]


def gauss_markov(
    rng: np.random.Generator,
    n: int,
    dt: float,
    sigma: float | np.ndarray,
    tau: float,
    dim: int = 1,
    x0: np.ndarray | None = None,
) -> np.ndarray:
    """First-order Gauss–Markov process sampled every ``dt`` (exact discretisation).

    Parameters
    ----------
    rng : numpy.random.Generator
    n : int
        Number of samples.
    dt : float
        Sample interval, s.
    sigma : float or array (dim,)
        Stationary standard deviation.
    tau : float
        Correlation time, s.
    dim : int
    x0 : array (dim,), optional
        Initial value; drawn from the stationary distribution if omitted.

    Returns
    -------
    ndarray, shape (n, dim)
    """
    if not tau > 0:
        raise ValueError(f"tau: {tau} must be > 0")
    sigma = np.broadcast_to(np.asarray(sigma, float), (dim,))
    phi = np.exp(-dt / tau)
    q = sigma * np.sqrt(1.0 - phi * phi)
    w = rng.standard_normal((n, dim)) * q
    x = np.empty((n, dim))
    x[0] = sigma * rng.standard_normal(dim) if x0 is None else x0
    # scipy.signal.lfilter would do the same recursion; this form is exact for any phi.
    from scipy.signal import lfilter

    if n > 1:
        zi = (phi * x[0])[None, :]
        x[1:] = lfilter([1.0], [1.0, -phi], w[1:], axis=0, zi=zi)[0]
    return x


# ----------------------------------------------------------------------------------------- IMU
@dataclass(frozen=True)
class ImuParams:
    """Low-cost MEMS IMU (EuRoC/Kalibr parameter names and units).

    Defaults are the published ADIS16448 values of the EuRoC MAV dataset's ``imu0/sensor.yaml``
    (gyro noise 1.6968e-4 rad/s/√Hz, gyro random walk 1.9393e-5 rad/s²/√Hz, accelerometer noise
    2.0e-3 m/s²/√Hz, accelerometer random walk 3.0e-3 m/s³/√Hz), a common reference for
    low-cost UAV IMUs; turn-on biases are those of an InvenSense MPU-6000-class part after
    factory calibration (gyro 0.2 °/s ≈ 3.5e-3 rad/s, accelerometer 5 mg ≈ 0.05 m/s²).
    """

    rate_hz: float = 100.0
    gyroscope_noise_density: float = 1.6968e-4
    gyroscope_random_walk: float = 1.9393e-5
    accelerometer_noise_density: float = 2.0e-3
    accelerometer_random_walk: float = 3.0e-3
    gyroscope_turn_on_bias_sigma: float = 3.5e-3
    accelerometer_turn_on_bias_sigma: float = 0.05

    def __post_init__(self) -> None:
        if not 10.0 <= self.rate_hz <= 1000.0:
            raise ValueError(f"imu.rate_hz: {self.rate_hz} outside [10, 1000] Hz")
        for name in (
            "gyroscope_noise_density",
            "gyroscope_random_walk",
            "accelerometer_noise_density",
            "accelerometer_random_walk",
            "gyroscope_turn_on_bias_sigma",
            "accelerometer_turn_on_bias_sigma",
        ):
            v = getattr(self, name)
            if not (np.isfinite(v) and v >= 0):
                raise ValueError(f"imu.{name}: {v} must be finite and >= 0")


@dataclass(frozen=True)
class ImuOutput:
    """IMU samples and the true biases (arrays of shape (N, 3))."""

    t: np.ndarray
    w_b: np.ndarray
    f_b: np.ndarray
    b_g: np.ndarray
    b_a: np.ndarray


def simulate_imu(
    params: ImuParams, t: np.ndarray, w_ib_b: np.ndarray, f_b: np.ndarray, rng: np.random.Generator
) -> ImuOutput:
    """Add white noise, bias random walk and turn-on bias to ideal IMU outputs.

    Parameters
    ----------
    params : ImuParams
    t : array (N,), s — uniformly spaced at ``1 / params.rate_hz``
    w_ib_b, f_b : arrays (N, 3) — ideal gyro (rad/s) and accelerometer (m/s²) outputs
    rng : numpy.random.Generator

    Returns
    -------
    ImuOutput
    """
    n = t.size
    dt = 1.0 / params.rate_hz
    # Discrete white noise of a continuous density N: sigma_d = N / sqrt(dt).
    bg0 = params.gyroscope_turn_on_bias_sigma * rng.standard_normal(3)
    ba0 = params.accelerometer_turn_on_bias_sigma * rng.standard_normal(3)
    b_g = bg0 + np.cumsum(params.gyroscope_random_walk * np.sqrt(dt) * rng.standard_normal((n, 3)), axis=0)
    b_a = ba0 + np.cumsum(params.accelerometer_random_walk * np.sqrt(dt) * rng.standard_normal((n, 3)), axis=0)
    b_g -= b_g[0] - bg0
    b_a -= b_a[0] - ba0
    w = w_ib_b + b_g + params.gyroscope_noise_density / np.sqrt(dt) * rng.standard_normal((n, 3))
    f = f_b + b_a + params.accelerometer_noise_density / np.sqrt(dt) * rng.standard_normal((n, 3))
    return ImuOutput(t=t, w_b=w, f_b=f, b_g=b_g, b_a=b_a)


# ---------------------------------------------------------------------------------- magnetometer
@dataclass(frozen=True)
class MagParams:
    """Three-axis magnetometer with a disturbance-driven heading error.

    The earth field ``m_n`` defaults to a mid-latitude Europe value (total 46 µT, inclination
    56°, declination 3°: WMM at ~40.8° N, 14.3° E). Magnetic disturbances (motor currents,
    nearby structures) are modelled as a horizontal field disturbance in NED following a
    Gauss–Markov process whose size gives a heading error of ``heading_error_deg`` (1σ):
    this is what limits magnetometer-aided heading to several degrees.
    """

    rate_hz: float = 50.0
    field_total_T: float = 46e-6
    inclination_deg: float = 56.0
    declination_deg: float = 3.0
    noise_T: float = 0.3e-6
    heading_error_deg: float = 4.0
    disturbance_tau_s: float = 60.0

    def __post_init__(self) -> None:
        if not 1.0 <= self.rate_hz <= 1000.0:
            raise ValueError(f"mag.rate_hz: {self.rate_hz} outside [1, 1000] Hz")
        if not 1e-6 < self.field_total_T < 1e-4:
            raise ValueError(f"mag.field_total_T: {self.field_total_T} T is not an earth field (µT given as T?)")
        if not 0 <= self.heading_error_deg <= 45:
            raise ValueError(f"mag.heading_error_deg: {self.heading_error_deg} outside [0, 45]")
        if not self.noise_T >= 0:
            raise ValueError("mag.noise_T: must be >= 0")

    @property
    def m_n(self) -> np.ndarray:
        """Earth field in NED, T, shape (3,)."""
        inc, dec = np.radians(self.inclination_deg), np.radians(self.declination_deg)
        return self.field_total_T * np.array([np.cos(inc) * np.cos(dec), np.cos(inc) * np.sin(dec), np.sin(inc)])


def simulate_mag(params: MagParams, truth: TrajectorySample, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Magnetometer samples in body axes at the truth times.

    Returns
    -------
    m_b : ndarray (N, 3), T
    heading_error : ndarray (N,), rad — the heading error the disturbance alone causes
        (for reference; stored with the truth)
    """
    n = truth.t.size
    dt = float(np.median(np.diff(truth.t))) if n > 1 else 1.0
    m_n = params.m_n
    h = np.hypot(m_n[0], m_n[1])
    sig = h * np.tan(np.radians(params.heading_error_deg))
    d_h = gauss_markov(rng, n, dt, sig, params.disturbance_tau_s, dim=2)
    dist_n = np.column_stack([d_h, np.zeros(n)])
    field_n = m_n + dist_n
    m_b = np.einsum("nji,nj->ni", truth.C_nb, field_n) + params.noise_T * rng.standard_normal((n, 3))
    heading_error = np.arctan2(field_n[:, 1], field_n[:, 0]) - np.arctan2(m_n[1], m_n[0])
    return m_b, heading_error


# ---------------------------------------------------------------------------------- barometer
@dataclass(frozen=True)
class BaroParams:
    """Barometric altimeter (MS5611-class): noise 0.3 m, drift as a 1.5 m Gauss–Markov (τ 300 s).

    Pressure follows the ICAO standard atmosphere from the true ellipsoidal height (the geoid
    undulation and weather offset go into the drifting bias).
    """

    rate_hz: float = 10.0
    noise_m: float = 0.3
    bias_sigma_m: float = 1.5
    bias_tau_s: float = 300.0

    def __post_init__(self) -> None:
        if not 0.1 <= self.rate_hz <= 200:
            raise ValueError(f"baro.rate_hz: {self.rate_hz} outside [0.1, 200] Hz")
        if self.noise_m < 0 or self.bias_sigma_m < 0:
            raise ValueError("baro: noise_m and bias_sigma_m must be >= 0")


def isa_pressure(h_m: np.ndarray) -> np.ndarray:
    """ICAO standard-atmosphere pressure (Pa) at geopotential height ``h_m`` (troposphere)."""
    return 101325.0 * (1.0 - 2.25577e-5 * np.asarray(h_m, float)) ** 5.25588


def simulate_baro(params: BaroParams, h_true: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Barometric altitude (m) and pressure (Pa) for true heights ``h_true`` sampled at ``rate_hz``."""
    n = h_true.size
    bias = gauss_markov(rng, n, 1.0 / params.rate_hz, params.bias_sigma_m, params.bias_tau_s)[:, 0]
    alt = h_true + bias + params.noise_m * rng.standard_normal(n)
    return alt, isa_pressure(alt)


# --------------------------------------------------------------------------------------- AHRS
@dataclass(frozen=True)
class AhrsParams:
    """The autopilot's own coarse attitude estimate (the paper's navigation hint).

    Its heading comes from the magnetometer and is poor: a per-flight offset drawn from
    N(heading_bias_deg, heading_bias_sigma_deg) plus a slowly varying Gauss–Markov error
    (heading_sigma_deg, heading_tau_s), matching the paper's Table 3 (detection prediction in u
    off by hundreds of px). Roll and pitch are bounded by gravity (tilt_sigma_deg, tilt_tau_s),
    (the slow errors are smooth processes with a correlation time ``*_tau_s``; see
    :func:`simulate_ahrs`)
    and frame-to-frame changes are good (gyro-propagated): a small white noise ``noise_deg``
    per sample, which with the relative motion reproduces its Table 4.

    Tilt transients (``tilt_transient_rate_hz`` > 0; off by default and in every preset):
    episodes of a large roll/pitch error, the way a low-cost AHRS that levels on the
    accelerometer is pulled off during aggressive manoeuvres. Episodes start at that mean rate
    (gamma-distributed intervals, :func:`tilt_transients`); each adds an offset
    ``a ~ N(0, tilt_transient_sigma_deg² I₂)`` (its norm clipped at 2σ) to (roll, pitch), with
    the shape ``(s/τ)² exp(2(1 − s/τ))`` of the time ``s`` since its start (0 at the start
    with zero slope, 1 at ``s = τ = tilt_transient_tau_s``, then an exponential recovery).
    They make the error heavy-tailed: the paper's FT 2 has a detection v-error std of 67.1 px
    (Table 3) with the target outside a 100-px stripe in only 23 % of the frames (Section
    5.3), which no Gaussian error does (it would put 47 % outside); docs/scenarios.md "AHRS
    tilt transients".
    """

    rate_hz: float = 50.0
    heading_bias_deg: float = 18.0
    heading_bias_sigma_deg: float = 4.0
    heading_sigma_deg: float = 10.0
    heading_tau_s: float = 60.0
    tilt_sigma_deg: float = 1.0
    tilt_tau_s: float = 20.0
    noise_deg: float = 0.1
    tilt_transient_rate_hz: float = 0.0
    tilt_transient_sigma_deg: float = 0.0
    tilt_transient_tau_s: float = 5.0

    def __post_init__(self) -> None:
        if not 1.0 <= self.rate_hz <= 1000.0:
            raise ValueError(f"ahrs.rate_hz: {self.rate_hz} outside [1, 1000] Hz")
        for k in ("heading_bias_sigma_deg", "heading_sigma_deg", "tilt_sigma_deg", "noise_deg",
                  "tilt_transient_rate_hz", "tilt_transient_sigma_deg"):
            if getattr(self, k) < 0:
                raise ValueError(f"ahrs.{k}: must be >= 0")
        for k in ("heading_tau_s", "tilt_tau_s", "tilt_transient_tau_s"):
            if not getattr(self, k) > 0:
                raise ValueError(f"ahrs.{k}: must be > 0")


#: Shape of the gamma-distributed intervals between AHRS tilt transients (1 = Poisson).
TRANSIENT_GAMMA_SHAPE = 4.0


def tilt_transients(rng: np.random.Generator, t: np.ndarray, rate_hz: float, sigma_rad: float,
                    tau_s: float) -> np.ndarray:
    """Sum of the AHRS tilt-error episodes of :class:`AhrsParams` at the times ``t``.

    Parameters
    ----------
    rng : numpy.random.Generator
    t : ndarray, shape (N,)
        Sample times, s (increasing).
    rate_hz : float
        Episode rate, 1/s: starts ``1/rate_hz`` apart on average, the intervals gamma-distributed
        with shape :data:`TRANSIENT_GAMMA_SHAPE`; episodes that started up to ``10 τ`` before
        ``t[0]`` are included, so the process is stationary from the first sample.
    sigma_rad : float
        Per-axis standard deviation of an episode's peak (roll, pitch) offset, rad; the
        offset's norm is clipped at ``2 sigma_rad``.
    tau_s : float
        Time from an episode's start to its peak, s.

    Returns
    -------
    ndarray, shape (N, 2)
        (roll, pitch) offsets, rad.
    """
    t = np.asarray(t, float)
    out = np.zeros((t.size, 2))
    if t.size == 0:
        return out
    t_lo, t_hi = float(t[0]) - 10.0 * tau_s, float(t[-1])
    # Gamma-distributed intervals (shape 4) instead of exponential ones: the aggressive phases
    # of a flight are spread over it, so that a 6-min flight does not go without one as a
    # Poisson process would leave it 4 % of the time (the count's variance is 4x smaller).
    k = TRANSIENT_GAMMA_SHAPE
    n_max = int(rate_hz * (t_hi - t_lo) * 3.0) + 8
    gaps = rng.gamma(k, 1.0 / (k * rate_hz), n_max)
    starts = t_lo + rng.uniform(0.0, 1.0) * gaps[0] + np.cumsum(gaps[1:]) - gaps[1]
    starts = starts[starts < t_hi]
    n = starts.size
    amps = sigma_rad * rng.standard_normal((n, 2))
    # An AHRS that levels on gravity is not pulled off by tens of degrees: the peak offset's
    # norm is bounded at 2 sigma.
    norm = np.linalg.norm(amps, axis=1, keepdims=True)
    amps = amps * np.minimum(1.0, 2.0 * sigma_rad / np.maximum(norm, 1e-300))
    for t_k, a_k in zip(starts, amps):
        j0 = int(np.searchsorted(t, t_k))
        x = (t[j0:] - t_k) / tau_s
        x = x[x < 20.0]  # exp(2 (1 - 20)) ~ 3e-17: the episode is over
        out[j0: j0 + x.size] += np.outer(x * x * np.exp(2.0 * (1.0 - x)), a_k)
    return out


def simulate_ahrs(params: AhrsParams, truth: TrajectorySample, rng: np.random.Generator) -> np.ndarray:
    """Coarse attitude ``C_nb_ahrs`` at the truth times, shape (N, 3, 3).

    The error is applied as Euler-angle offsets (roll, pitch, heading) of the true attitude,
    the way an AHRS's errors show in its reported angles. The slow parts are smooth random
    processes (quintic splines through Gaussian knots ``*_tau_s`` apart) rather than
    Gauss–Markov processes: a magnetometer-driven heading error changes with position and
    heading, smoothly, so its change over one frame interval stays small while its magnitude
    is many degrees — which is what the paper's Tables 3 and 4 show together.
    """
    t = np.asarray(truth.t, float)
    d2r = np.pi / 180.0
    t0, t1 = float(t[0]), float(t[-1]) + 1e-6
    bias = rng.normal(params.heading_bias_deg, params.heading_bias_sigma_deg) * d2r
    dpsi = bias + np.asarray(smooth_random(rng, t0, t1, params.heading_tau_s, params.heading_sigma_deg * d2r)(t))
    dtilt = np.asarray(smooth_random(rng, t0, t1, params.tilt_tau_s, params.tilt_sigma_deg * d2r, dim=2)(t))
    noise = params.noise_deg * d2r * rng.standard_normal((t.size, 3))
    if params.tilt_transient_rate_hz > 0 and params.tilt_transient_sigma_deg > 0:
        # Drawn after everything else, so a scenario without transients keeps its stream.
        dtilt = dtilt + tilt_transients(rng, t, params.tilt_transient_rate_hz,
                                        params.tilt_transient_sigma_deg * d2r,
                                        params.tilt_transient_tau_s)
    eul = truth.euler
    return so3.euler_to_dcm(
        eul[:, 0] + dtilt[:, 0] + noise[:, 0],
        eul[:, 1] + dtilt[:, 1] + noise[:, 1],
        eul[:, 2] + dpsi + noise[:, 2],
    )


# ------------------------------------------------------------------------------------- camera
@dataclass(frozen=True)
class CameraTiming:
    """Camera rate, timing errors and mount.

    Attributes
    ----------
    rate_hz : float
        Frame rate (1 Hz in the paper; 1–30 Hz supported).
    mount_rpy_deg : tuple
        Calibrated mount as roll, pitch, yaw of the camera's *forward-right-down* axes relative
        to the body (0, 0, 0 = looking forward); ``T_BS`` in ``sensor.yaml`` is built from it.
    misalignment_sigma_deg : float
        1σ per axis of the true mount's deviation from the calibrated one (default 0.02°).
    time_offset_s : float
        Constant offset: file timestamp − true exposure mid-time (default 1 ms).
    jitter_s : float
        1σ of the per-frame timestamp jitter (default 1 ms… 0.5 ms).
    start_s : float
        Time of the first frame, s.
    """

    rate_hz: float = 1.0
    mount_rpy_deg: tuple[float, float, float] = (0.0, 0.0, 0.0)
    misalignment_sigma_deg: float = 0.02
    time_offset_s: float = 1.0e-3
    jitter_s: float = 0.5e-3
    start_s: float = 0.5

    def __post_init__(self) -> None:
        if not 0.1 <= self.rate_hz <= 60:
            raise ValueError(f"camera.rate_hz: {self.rate_hz} outside [0.1, 60] Hz")
        if len(self.mount_rpy_deg) != 3:
            raise ValueError("camera.mount_rpy_deg: expected 3 angles")
        if self.misalignment_sigma_deg < 0 or self.jitter_s < 0:
            raise ValueError("camera: misalignment_sigma_deg and jitter_s must be >= 0")
        if abs(self.time_offset_s) > 0.5:
            raise ValueError(f"camera.time_offset_s: {self.time_offset_s} s is implausible")

    @property
    def C_bc(self) -> np.ndarray:
        """Calibrated mount ``C_bc`` (camera → body), shape (3, 3).

        The camera frame is x right, y down, z forward (OpenCV); a camera looking along the body
        x axis has ``C_bc = [[0, 0, 1], [1, 0, 0], [0, 1, 0]]`` before the mount rotation.
        """
        r, p, y = np.radians(self.mount_rpy_deg)
        C_b_cfrd = so3.euler_to_dcm(r, p, y)  # camera forward-right-down axes → body
        C_cfrd_c = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
        return C_b_cfrd @ C_cfrd_c


def mount_misalignment(timing: CameraTiming, rng: np.random.Generator) -> np.ndarray:
    """True mount ``C_bc_true = C_bc_cal @ exp(δ)`` with δ ~ N(0, σ²) per axis (camera axes)."""
    delta = np.radians(timing.misalignment_sigma_deg) * rng.standard_normal(3)
    return timing.C_bc @ so3.exp(delta)


def camera_times(timing: CameraTiming, duration_s: float, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Frame times.

    Returns
    -------
    t_true : ndarray (K,), s — true exposure mid-times (uniform at the nominal rate)
    t_stamp : ndarray (K,), s — what the camera stamps on the frame (offset + jitter)
    """
    t_true = timing.start_s + np.arange(0.0, duration_s - timing.start_s, 1.0 / timing.rate_hz)
    t_stamp = t_true + timing.time_offset_s + timing.jitter_s * rng.standard_normal(t_true.size)
    # Stamps must stay strictly increasing even with a large jitter.
    eps = 1e-6 * np.arange(t_stamp.size)
    t_stamp = np.maximum.accumulate(t_stamp - eps) + eps
    return t_true, t_stamp


# ------------------------------------------------------------------------------------ data link
@dataclass(frozen=True)
class LinkParams:
    """Inter-vehicle data link: what the sender broadcasts and how it arrives.

    Each broadcast carries the sender's navigation solution at its validity time (its GNSS fix:
    position, covariance, velocity). The message leaves ``processing_s`` after the validity
    time and arrives after ``latency_s`` (+ Gaussian jitter, truncated at 0); a message is lost
    with probability ``drop_prob`` (independent), so that the receiver sees drop-outs.
    """

    rate_hz: float = 1.0
    processing_s: float = 0.02
    latency_s: float = 0.05
    latency_jitter_s: float = 0.01
    drop_prob: float = 0.0

    def __post_init__(self) -> None:
        if not 0.1 <= self.rate_hz <= 100:
            raise ValueError(f"link.rate_hz: {self.rate_hz} outside [0.1, 100] Hz")
        if not 0.0 <= self.drop_prob < 1.0:
            raise ValueError(f"link.drop_prob: {self.drop_prob} outside [0, 1)")
        for k in ("processing_s", "latency_s", "latency_jitter_s"):
            if not 0.0 <= getattr(self, k) <= 10.0:
                raise ValueError(f"link.{k}: {getattr(self, k)} outside [0, 10] s")


@dataclass(frozen=True)
class LinkMessages:
    """Messages as received (arrays of length M, sorted by receive time)."""

    recv_t: np.ndarray
    send_t: np.ndarray
    valid_t: np.ndarray
    index: np.ndarray = field(repr=False)  #: index of the broadcast solution each message carries


def simulate_link(params: LinkParams, valid_t: np.ndarray, rng: np.random.Generator) -> LinkMessages:
    """Which broadcasts arrive, and when.

    Parameters
    ----------
    valid_t : array (K,)
        Validity times of the sender's solutions (e.g. its GNSS fix epochs), s. The sender
        broadcasts the most recent solution every ``1 / rate_hz`` seconds (every solution when
        the rates match).
    """
    valid_t = np.asarray(valid_t, float)
    if valid_t.size == 0:
        e = np.zeros(0)
        return LinkMessages(e, e, e, np.zeros(0, int))
    t_b = np.arange(valid_t[0], valid_t[-1] + 1e-9, 1.0 / params.rate_hz)
    idx = np.searchsorted(valid_t, t_b + 1e-9, side="right") - 1
    idx = np.unique(idx[idx >= 0])
    send = valid_t[idx] + params.processing_s
    lat = np.maximum(params.latency_s + params.latency_jitter_s * rng.standard_normal(idx.size), 0.0)
    keep = rng.random(idx.size) >= params.drop_prob
    recv = send + lat
    order = np.argsort(recv[keep], kind="stable")
    return LinkMessages(recv[keep][order], send[keep][order], valid_t[idx][keep][order], idx[keep][order])
