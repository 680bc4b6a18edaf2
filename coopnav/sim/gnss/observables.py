"""Simulated GPS L1 C/A observables for several receivers sharing one sky.

Errors common to nearby receivers are drawn once (:func:`draw_common_errors`) and evaluated
at each receiver's own transmit times and pierce points; receiver errors (clock, multipath,
noise, ambiguities) are drawn per receiver (:func:`simulate_receiver`).
:func:`simulate_gnss` does both for a list of receivers. See the package docstring
(:mod:`coopnav.sim.gnss`) for the observation equations and the raw-table convention.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field, fields

import numpy as np

from coopnav.geodesy import C_LIGHT, OMEGA_IE, C_en_at, Origin, ecef_to_geodetic, ecef_to_ned

from .almanac import LAMBDA_L1, SECONDS_PER_WEEK, Almanac, rotate_earth, satellite_states
from .atmosphere import (
    R_EARTH_MEAN,
    iono_obliquity,
    klobuchar_delay,
    pierce_point,
    tropo_mapping,
    tropo_zenith_delay,
    vertical_delay_shape,
)
from .masks import CanyonMask, ElevationMask

__all__ = [
    "ConstellationErrorParams",
    "ReceiverErrorParams",
    "CommonErrors",
    "ReceiverInput",
    "RawObservations",
    "GnssTruth",
    "SimulatedReceiver",
    "RAW_COLUMNS",
    "draw_common_errors",
    "simulate_receiver",
    "simulate_gnss",
    "code_noise_sigma",
    "phase_noise_sigma",
    "doppler_noise_sigma",
    "cn0_model",
]

CHIP_LENGTH_M = C_LIGHT / 1.023e6  #: C/A code chip length, m (293 m)
_N_WAVES = 8  # sinusoids per slowly varying common error (smooth, stationary, cheap)
_LIGHT_TIME_ITERATIONS = 3  # each iteration shrinks the transmit-time error by ~|rho_dot|/c


def _check_positive(obj, names: Sequence[str], allow_zero: bool = False) -> None:
    for name in names:
        v = getattr(obj, name)
        bad = (not np.isfinite(v)) or (v < 0.0 if allow_zero else v <= 0.0)
        if bad:
            rel = ">= 0" if allow_zero else "> 0"
            raise ValueError(f"{name}: {v} must be finite and {rel}")


def _readonly(a) -> np.ndarray:
    a = np.array(a, copy=True)
    a.setflags(write=False)
    return a


# --------------------------------------------------------------------------------------------
# Parameters
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ConstellationErrorParams:
    """Errors common to all receivers of a flight (signal in space and atmosphere).

    The almanac plays the part of the broadcast navigation message: its orbit and clock are
    what receivers compute; the *true* satellite differs from it by the broadcast ephemeris and
    clock errors below (not by the km-level error a real almanac has).

    Parameters
    ----------
    sv_clock_sigma_m : float
        1-sigma broadcast clock error, m (default 0.5).
    ephemeris_sigma_radial_m, ephemeris_sigma_along_m, ephemeris_sigma_cross_m : float
        1-sigma broadcast orbit error in the radial/along-track/cross-track frame, m
        (defaults 0.3 / 1.0 / 0.5). With the clock this gives a signal-in-space range error
        (SISRE) of about 0.6 m RMS, as measured for GPS broadcast ephemerides (Montenbruck,
        Steigenberger, Hauschild, GPS Solutions 19, 2015: GPS SISRE 0.5-0.7 m; the GPS SPS PS
        2020 bounds it at 2.0 m RMS per satellite).
    orbit_clock_timescale_s : float
        Time scale of the orbit/clock errors (periods drawn in [0.5, 2] x this), s. Hours: they
        are nearly constant over a flight.
    iono_true_to_model : float
        Ratio of the true vertical delay to the Klobuchar shape (default 1.7). With the random
        part below, the broadcast model removes on average about half of the true delay
        (mean residual 41 %, RMS residual ~45 % of the delay), Klobuchar's design figure of
        ~50 % RMS reduction (IEEE Trans. AES 23(3), 1987).
    iono_variation : float
        Relative 1-sigma of the smooth random part of the vertical delay field (default 0.2).
    iono_wavelength_m : float
        Spatial scale of that random part (wavelengths in [0.5, 2] x this), m (1500 km).
    iono_timescale_s : float
        Its time scale, s (1 h).
    iono_shell_height_m : float
        Thin-shell height, m (350 km).
    tropo_zenith_error : float
        Relative 1-sigma error of the model zenith delay (default 0.03, i.e. ~7 cm at sea
        level, the size of the Saastamoinen standard-atmosphere error; mostly wet delay).
    tropo_timescale_s : float
        Its time scale, s.
    """

    sv_clock_sigma_m: float = 0.5
    ephemeris_sigma_radial_m: float = 0.3
    ephemeris_sigma_along_m: float = 1.0
    ephemeris_sigma_cross_m: float = 0.5
    orbit_clock_timescale_s: float = 7200.0
    iono_true_to_model: float = 1.7
    iono_variation: float = 0.2
    iono_wavelength_m: float = 1.5e6
    iono_timescale_s: float = 3600.0
    iono_shell_height_m: float = 350e3
    tropo_zenith_error: float = 0.03
    tropo_timescale_s: float = 3600.0

    def __post_init__(self) -> None:
        _check_positive(self, ("sv_clock_sigma_m", "ephemeris_sigma_radial_m",
                               "ephemeris_sigma_along_m", "ephemeris_sigma_cross_m",
                               "iono_true_to_model", "iono_variation", "tropo_zenith_error"),
                        allow_zero=True)
        _check_positive(self, ("orbit_clock_timescale_s", "iono_wavelength_m",
                               "iono_timescale_s", "iono_shell_height_m", "tropo_timescale_s"))
        if self.iono_variation >= 0.5:
            raise ValueError(f"iono_variation: {self.iono_variation} must be < 0.5 "
                             "(the delay field would go negative)")


@dataclass(frozen=True)
class ReceiverErrorParams:
    """Error model of one single-frequency receiver and antenna (defaults: u-blox LEA-6T class).

    Defaults and where they come from:

    * C/N0 47 dB-Hz at zenith falling to 33 dB-Hz at the horizon (quadratic in zenith angle):
      typical of a small patch antenna and a -162 dBm-sensitivity receiver in open sky
      (u-blox LEA-6 data sheet GPS.G6-HW-09004; Groves, *Principles of GNSS, Inertial, and
      Multisensor Integrated Navigation Systems*, 2nd ed. 2013, ch. 9). Up to 6 dB more
      loss within 5 deg of a wall edge (diffraction), 1 dB epoch-to-epoch fluctuation.
    * Tracking noise from the standard thermal-noise formulas (Kaplan & Hegarty,
      *Understanding GPS*, 2nd ed. 2006, sec. 5.6): carrier-aided DLL 0.1 Hz, early-late
      spacing 0.5 chip, 20 ms integration -> 0.21 m at 47 dB-Hz, 0.8 m at 35 dB-Hz; PLL 15 Hz
      -> 0.5-2 mm plus a 2.5 mm floor (oscillator and vibration); FLL-type Doppler noise, 2 Hz
      -> 0.1 Hz (2 cm/s) at 47 dB-Hz. The LEA-6 data sheet gives 0.1 m/s velocity accuracy
      and 2.5 m CEP horizontal position, which these reproduce in the solver.
    * Multipath as first-order Gauss-Markov per satellite, 1-sigma ``zenith / sin(el)``: code
      0.2 m, carrier 3 mm (capped at lambda/8) at zenith, correlation time 15 s; the
      ``multipath_scale`` multiplies both (set 3-5 in an urban canyon).
    * Clock: TCXO, two-state model with Allan-variance coefficients h0 = 2e-19 s,
      h-2 = 2e-20 1/s (Brown & Hwang, *Introduction to Random Signals and Applied Kalman
      Filtering*, 4th ed. 2012, ch. 9, typical TCXO values): q_bias = c^2 h0 / 2 = 9.0e-3 m^2/s,
      q_drift = 2 pi^2 c^2 h-2 = 3.5e-2 m^2/s^3. Initial bias N(0, 10 us), drift N(0, 0.2 ppm).

    Parameters
    ----------
    cn0_zenith_dbhz, cn0_horizon_dbhz : float
        C/N0 at 90 deg and 0 deg elevation, dB-Hz.
    cn0_edge_loss_db : float
        Extra loss of a ray grazing an obstacle edge, dB.
    cn0_edge_ramp_deg : float
        Elevation margin above the obstacle over which that loss fades out, deg.
    cn0_noise_db : float
        1-sigma C/N0 fluctuation per epoch, dB.
    dll_bandwidth_hz, correlator_spacing_chips, integration_time_s : float
        Code loop parameters.
    pll_bandwidth_hz : float
        Carrier loop noise bandwidth, Hz.
    phase_noise_floor_m : float
        Carrier noise floor added in quadrature, m.
    fll_bandwidth_hz : float
        Frequency-loop bandwidth used for the Doppler noise, Hz.
    code_multipath_zenith_m, phase_multipath_zenith_m : float
        Multipath 1-sigma at zenith, m.
    multipath_tau_s : float
        Multipath correlation time, s.
    multipath_scale : float
        Environment factor on multipath (1 open sky).
    clock_h0, clock_h_minus2 : float
        Oscillator Allan-variance coefficients (white frequency, random-walk frequency).
    clock_bias0_sigma_s, clock_drift0_sigma : float
        1-sigma initial clock bias (s) and drift (s/s).
    ambiguity_max_cycles : int
        Integer ambiguities are uniform in [-max, max].
    nlos_prob : float
        Non-line-of-sight reception (a canyon mask only; 0 = off, the default): the share of
        the time a satellite the walls hide is tracked anyway, through a reflection off the
        opposite wall, in [0, 1). Episodes per satellite are a two-state Markov chain with
        mean NLOS duration ``nlos_episode_s``; the reflected path is longer by
        ``2 d cos(el) |sin(az − axis)|`` (``d`` the distance to the reflecting wall), which
        delays code and carrier alike (the Doppler is left at the direct path's), and the
        signal is ``nlos_cn0_loss_db`` weaker. Drawn from a child of the receiver's generator,
        so that every other error of the flight is the same with and without it.
    nlos_episode_s : float
        Mean duration of an NLOS episode, s.
    nlos_cn0_loss_db : float
        C/N0 loss of a reflected signal, dB.
    """

    cn0_zenith_dbhz: float = 47.0
    cn0_horizon_dbhz: float = 33.0
    cn0_edge_loss_db: float = 6.0
    cn0_edge_ramp_deg: float = 5.0
    cn0_noise_db: float = 1.0
    dll_bandwidth_hz: float = 0.1
    correlator_spacing_chips: float = 0.5
    integration_time_s: float = 0.02
    pll_bandwidth_hz: float = 15.0
    phase_noise_floor_m: float = 0.0025
    fll_bandwidth_hz: float = 2.0
    code_multipath_zenith_m: float = 0.2
    phase_multipath_zenith_m: float = 0.003
    multipath_tau_s: float = 15.0
    multipath_scale: float = 1.0
    clock_h0: float = 2.0e-19
    clock_h_minus2: float = 2.0e-20
    clock_bias0_sigma_s: float = 1.0e-5
    clock_drift0_sigma: float = 2.0e-7
    ambiguity_max_cycles: int = 1_000_000
    nlos_prob: float = 0.0
    nlos_episode_s: float = 20.0
    nlos_cn0_loss_db: float = 8.0

    def __post_init__(self) -> None:
        _check_positive(self, ("cn0_zenith_dbhz", "cn0_horizon_dbhz", "cn0_edge_ramp_deg",
                               "dll_bandwidth_hz", "correlator_spacing_chips",
                               "integration_time_s", "pll_bandwidth_hz", "fll_bandwidth_hz",
                               "multipath_tau_s"))
        _check_positive(self, ("cn0_edge_loss_db", "cn0_noise_db", "phase_noise_floor_m",
                               "code_multipath_zenith_m", "phase_multipath_zenith_m",
                               "multipath_scale", "clock_h0", "clock_h_minus2",
                               "clock_bias0_sigma_s", "clock_drift0_sigma"), allow_zero=True)
        if self.cn0_horizon_dbhz > self.cn0_zenith_dbhz:
            raise ValueError(f"cn0_horizon_dbhz: {self.cn0_horizon_dbhz} exceeds "
                             f"cn0_zenith_dbhz {self.cn0_zenith_dbhz}")
        if self.cn0_zenith_dbhz > 60.0:
            raise ValueError(f"cn0_zenith_dbhz: {self.cn0_zenith_dbhz} dB-Hz is not a GPS "
                             "signal level (< 60)")
        if not 0.0 < self.correlator_spacing_chips <= 1.0:
            raise ValueError(f"correlator_spacing_chips: {self.correlator_spacing_chips} "
                             "outside (0, 1]")
        if int(self.ambiguity_max_cycles) < 0:
            raise ValueError(f"ambiguity_max_cycles: {self.ambiguity_max_cycles} must be >= 0")
        if not 0.0 <= self.nlos_prob < 1.0:
            raise ValueError(f"nlos_prob: {self.nlos_prob} outside [0, 1)")
        _check_positive(self, ("nlos_episode_s",))
        _check_positive(self, ("nlos_cn0_loss_db",), allow_zero=True)

    def clock_q(self) -> tuple[float, float]:
        """White-noise densities of the two-state clock: (q_bias m^2/s, q_drift m^2/s^3)."""
        return (0.5 * self.clock_h0 * C_LIGHT**2,
                2.0 * np.pi**2 * self.clock_h_minus2 * C_LIGHT**2)


def cn0_model(elevation: np.ndarray, params: ReceiverErrorParams) -> np.ndarray:
    """Open-sky C/N0 against elevation, dB-Hz (quadratic in the zenith angle,
    :func:`filters.models.pseudorange.open_sky_cn0`)."""
    from filters.models.pseudorange import open_sky_cn0

    return open_sky_cn0(elevation, params.cn0_zenith_dbhz, params.cn0_horizon_dbhz)


def code_noise_sigma(cn0_dbhz: np.ndarray, params: ReceiverErrorParams) -> np.ndarray:
    """DLL thermal noise 1-sigma (early-minus-late power discriminator), m."""
    cn0 = 10.0 ** (np.asarray(cn0_dbhz, float) / 10.0)
    d, B, T = params.correlator_spacing_chips, params.dll_bandwidth_hz, params.integration_time_s
    return CHIP_LENGTH_M * np.sqrt(B * d / (2.0 * cn0) * (1.0 + 2.0 / (T * cn0 * (2.0 - d))))


def phase_noise_sigma(cn0_dbhz: np.ndarray, params: ReceiverErrorParams) -> np.ndarray:
    """PLL thermal noise plus floor, 1-sigma, m."""
    cn0 = 10.0 ** (np.asarray(cn0_dbhz, float) / 10.0)
    B, T = params.pll_bandwidth_hz, params.integration_time_s
    thermal = LAMBDA_L1 / (2.0 * np.pi) * np.sqrt(B / cn0 * (1.0 + 1.0 / (2.0 * T * cn0)))
    return np.hypot(thermal, params.phase_noise_floor_m)


def doppler_noise_sigma(cn0_dbhz: np.ndarray, params: ReceiverErrorParams) -> np.ndarray:
    """Frequency-tracking noise 1-sigma, Hz."""
    cn0 = 10.0 ** (np.asarray(cn0_dbhz, float) / 10.0)
    B, T = params.fll_bandwidth_hz, params.integration_time_s
    return 1.0 / (2.0 * np.pi * T) * np.sqrt(4.0 * B / cn0 * (1.0 + 1.0 / (T * cn0)))


# --------------------------------------------------------------------------------------------
# Common errors
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class CommonErrors:
    """One draw of the errors shared by every receiver of a flight (see :func:`draw_common_errors`).

    Each slowly varying error is
    ``sigma * (sqrt(1/2) c0 + sqrt(1/J) sum_j cos(2 pi f_j t + phi_j))``
    (variance sigma^2, half constant, half periodic with periods of hours), a deterministic
    function of time once drawn, so that receivers with different epochs see the same errors.
    The ionosphere's random part is a sum of plane waves over the shell.

    Attributes
    ----------
    prn : ndarray (S,)
        Satellites the per-satellite arrays refer to (almanac order).
    clock_const, clock_freq, clock_phase : arrays (S,), (S, J), (S, J)
    orbit_const, orbit_freq, orbit_phase : arrays (S, 3), (S, 3, J), (S, 3, J)
        Radial, along-track, cross-track components.
    iono_k, iono_freq, iono_phase : arrays (J, 2), (J,), (J,)
        Wave vectors (north, east; rad/m), frequencies (Hz), phases.
    tropo_const, tropo_freq, tropo_phase : float, (J,), (J,)
    params : ConstellationErrorParams
    alpha, beta : Klobuchar coefficients of the almanac (shape of the true vertical delay)
    """

    prn: np.ndarray
    clock_const: np.ndarray
    clock_freq: np.ndarray
    clock_phase: np.ndarray
    orbit_const: np.ndarray
    orbit_freq: np.ndarray
    orbit_phase: np.ndarray
    iono_k: np.ndarray
    iono_freq: np.ndarray
    iono_phase: np.ndarray
    tropo_const: float
    tropo_freq: np.ndarray
    tropo_phase: np.ndarray
    params: ConstellationErrorParams
    alpha: tuple[float, float, float, float]
    beta: tuple[float, float, float, float]

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, np.ndarray):
                object.__setattr__(self, f.name, _readonly(v))

    def select(self, idx: np.ndarray) -> CommonErrors:
        """The same draw restricted to the satellites ``idx`` (index into ``prn``)."""
        kw = {f.name: getattr(self, f.name) for f in fields(self)}
        for name in ("prn", "clock_const", "clock_freq", "clock_phase", "orbit_const",
                     "orbit_freq", "orbit_phase"):
            kw[name] = kw[name][idx]
        return CommonErrors(**kw)

    @staticmethod
    def _slow(const, freq, phase, t):
        """Unit-variance slow process; ``t`` broadcast against ``const``'s shape."""
        J = freq.shape[-1]
        waves = np.cos(2.0 * np.pi * freq * t[..., None] + phase)
        return np.sqrt(0.5) * const + np.sqrt(1.0 / J) * waves.sum(axis=-1)

    @staticmethod
    def _slow_rate(freq, phase, t):
        J = freq.shape[-1]
        w = 2.0 * np.pi * freq
        return -np.sqrt(1.0 / J) * (w * np.sin(w * t[..., None] + phase)).sum(axis=-1)

    def sv_clock_error_m(self, t_gps_s: np.ndarray) -> np.ndarray:
        """True minus broadcast satellite clock, metres of range (c * dt), at (S, M) times."""
        t = np.asarray(t_gps_s, float)
        return self.params.sv_clock_sigma_m * self._slow(
            self.clock_const[:, None], self.clock_freq[:, None], self.clock_phase[:, None], t)

    def sv_clock_error_rate_m_s(self, t_gps_s: np.ndarray) -> np.ndarray:
        """Rate of :meth:`sv_clock_error_m`, m/s, at (S, M) times."""
        t = np.asarray(t_gps_s, float)
        return self.params.sv_clock_sigma_m * self._slow_rate(
            self.clock_freq[:, None], self.clock_phase[:, None], t)

    def orbit_error_rac(self, t_gps_s: np.ndarray) -> np.ndarray:
        """True minus broadcast position, radial/along/cross, m, shape (S, M, 3)."""
        t = np.asarray(t_gps_s, float)
        p = self.params
        sig = np.array([p.ephemeris_sigma_radial_m, p.ephemeris_sigma_along_m,
                        p.ephemeris_sigma_cross_m])
        return sig * self._slow(self.orbit_const[:, None, :], self.orbit_freq[:, None],
                                self.orbit_phase[:, None], t[..., None])

    def iono_vertical_m(self, lat_ipp, lon_ipp, t_gps_s) -> np.ndarray:
        """True vertical L1 delay at pierce points (rad) and GPS times, m."""
        lat_ipp = np.asarray(lat_ipp, float)
        lon_ipp = np.asarray(lon_ipp, float)
        t = np.asarray(t_gps_s, float)
        shape = vertical_delay_shape(lat_ipp, lon_ipp, np.mod(t, SECONDS_PER_WEEK),
                                     self.alpha, self.beta)
        x_n = R_EARTH_MEAN * lat_ipp
        x_e = R_EARTH_MEAN * np.cos(lat_ipp) * lon_ipp
        arg = (self.iono_k[:, 0] * x_n[..., None] + self.iono_k[:, 1] * x_e[..., None]
               + 2.0 * np.pi * self.iono_freq * t[..., None] + self.iono_phase)
        J = self.iono_freq.shape[0]
        delta = self.params.iono_variation * np.sqrt(2.0 / J) * np.cos(arg).sum(axis=-1)
        return self.params.iono_true_to_model * shape * (1.0 + delta)

    def tropo_factor(self, t_gps_s) -> np.ndarray:
        """True over model zenith tropospheric delay, dimensionless."""
        t = np.asarray(t_gps_s, float)
        return 1.0 + self.params.tropo_zenith_error * self._slow(
            self.tropo_const, self.tropo_freq, self.tropo_phase, t)


def draw_common_errors(almanac: Almanac, rng: np.random.Generator,
                       params: ConstellationErrorParams | None = None) -> CommonErrors:
    """Draw the errors shared by all receivers of one flight.

    Parameters
    ----------
    almanac : Almanac
        The satellites (the per-satellite errors follow its order).
    rng : numpy.random.Generator
    params : ConstellationErrorParams, optional

    Returns
    -------
    CommonErrors
    """
    params = params or ConstellationErrorParams()
    S, J = almanac.n_sat, _N_WAVES

    def periods(shape, scale):
        return 1.0 / (scale * rng.uniform(0.5, 2.0, size=shape))

    def phases(shape):
        return rng.uniform(0.0, 2.0 * np.pi, size=shape)

    clock_const = rng.standard_normal(S)
    clock_freq = periods((S, J), params.orbit_clock_timescale_s)
    clock_phase = phases((S, J))
    orbit_const = rng.standard_normal((S, 3))
    orbit_freq = periods((S, 3, J), params.orbit_clock_timescale_s)
    orbit_phase = phases((S, 3, J))
    direction = rng.uniform(0.0, 2.0 * np.pi, size=J)
    k = 2.0 * np.pi / (params.iono_wavelength_m * rng.uniform(0.5, 2.0, size=J))
    iono_k = np.stack([k * np.cos(direction), k * np.sin(direction)], axis=-1)
    iono_freq = periods(J, params.iono_timescale_s)
    iono_phase = phases(J)
    tropo_const = float(rng.standard_normal())
    tropo_freq = periods(J, params.tropo_timescale_s)
    tropo_phase = phases(J)
    return CommonErrors(
        prn=almanac.prn, clock_const=clock_const, clock_freq=clock_freq,
        clock_phase=clock_phase, orbit_const=orbit_const, orbit_freq=orbit_freq,
        orbit_phase=orbit_phase, iono_k=iono_k, iono_freq=iono_freq, iono_phase=iono_phase,
        tropo_const=tropo_const, tropo_freq=tropo_freq, tropo_phase=tropo_phase,
        params=params, alpha=almanac.klobuchar_alpha, beta=almanac.klobuchar_beta,
    )


# --------------------------------------------------------------------------------------------
# Receiver input and outputs
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ReceiverInput:
    """What the simulator knows about one receiver: its antenna trajectory and error model.

    Parameters
    ----------
    name : str
        Receiver (vehicle) name.
    t_s : ndarray (K,)
        Epoch times, s since flight start (true GPS time minus the flight's start time),
        strictly increasing.
    p_e : ndarray (K, 3)
        True antenna ECEF position at the epochs, m.
    v_e : ndarray (K, 3)
        True antenna ECEF velocity, m/s.
    mask : ElevationMask or CanyonMask
        Sky visibility.
    params : ReceiverErrorParams
        Error model (defaults: u-blox LEA-6T class).
    """

    name: str
    t_s: np.ndarray
    p_e: np.ndarray
    v_e: np.ndarray
    mask: ElevationMask | CanyonMask = ElevationMask()
    params: ReceiverErrorParams = ReceiverErrorParams()

    def __post_init__(self) -> None:
        t = np.asarray(self.t_s, float)
        if t.ndim != 1 or t.size == 0:
            raise ValueError(f"t_s: expected a non-empty 1-D array, got shape {t.shape}")
        if not np.all(np.isfinite(t)):
            raise ValueError("t_s: non-finite epoch time")
        if t.size > 1 and not np.all(np.diff(t) > 0.0):
            raise ValueError("t_s: epoch times must be strictly increasing")
        for name in ("p_e", "v_e"):
            a = np.asarray(getattr(self, name), float)
            if a.shape != (t.size, 3):
                raise ValueError(f"{name}: shape {a.shape}, expected ({t.size}, 3)")
            if not np.all(np.isfinite(a)):
                raise ValueError(f"{name}: non-finite value")
            object.__setattr__(self, name, _readonly(a))
        r = np.linalg.norm(self.p_e, axis=1)
        if np.any((r < 6.30e6) | (r > 6.42e6)):
            raise ValueError("p_e: positions are not ECEF near the earth's surface "
                             "(|p_e| outside 6300-6420 km; NED passed by mistake?)")
        if not isinstance(self.mask, ElevationMask | CanyonMask):
            raise ValueError(f"mask: expected ElevationMask or CanyonMask, got {type(self.mask)}")
        if not isinstance(self.params, ReceiverErrorParams):
            raise ValueError(f"params: expected ReceiverErrorParams, got {type(self.params)}")
        object.__setattr__(self, "t_s", _readonly(t))


#: Column names of :meth:`RawObservations.columns` (the ``gnss0/raw.csv`` layout), in order.
RAW_COLUMNS = (
    "t_s", "sv_id", "pseudorange_m", "carrier_phase_cycles", "doppler_hz", "cn0_dbhz",
    "sv_x_m", "sv_y_m", "sv_z_m", "sv_vx_m_s", "sv_vy_m_s", "sv_vz_m_s",
    "sv_clock_m", "sv_clock_drift_m_s", "iono_model_m", "tropo_model_m",
    "elevation_rad", "azimuth_rad", "lock_time_s",
)


@dataclass(frozen=True)
class RawObservations:
    """Raw-observation table of one receiver: one row per epoch and tracked satellite.

    Rows are sorted by time, then by ``sv_id``. All arrays have N rows.

    Attributes
    ----------
    name : str
    t0_gps_s : float
        GPS time of the flight start, s since the GPS epoch.
    t_s : (N,)
        Reception time, s since flight start (true GPS time; see the package docstring).
    sv_id : (N,) int
        GPS PRN.
    pseudorange_m : (N,)
        L1 C/A pseudorange, m.
    carrier_phase_cycles : (N,)
        L1 accumulated carrier phase, cycles (same sign as the pseudorange).
    doppler_hz : (N,)
        L1 Doppler, Hz (positive for an approaching satellite).
    cn0_dbhz : (N,)
    sv_p_e, sv_v_e : (N, 3)
        Satellite position (m) and velocity (m/s) from the broadcast orbit at the true transmit
        time, expressed in the ECEF frame of the reception time.
    sv_clock_m : (N,)
        Broadcast satellite clock correction c * dt_sv (incl. relativistic term), m.
    sv_clock_drift_m_s : (N,)
        Its rate, m/s.
    iono_model_m, tropo_model_m : (N,)
        Klobuchar and Saastamoinen/MOPS model delays for this ray, m.
    elevation, azimuth : (N,)
        Of the satellite at the antenna (local NED), rad.
    lock_time_s : (N,)
        Time since the start of continuous carrier tracking of this satellite, s (0 at the
        first epoch of a pass; cf. UBX-RXM-RAWX locktime).
    """

    name: str
    t0_gps_s: float
    t_s: np.ndarray
    sv_id: np.ndarray
    pseudorange_m: np.ndarray
    carrier_phase_cycles: np.ndarray
    doppler_hz: np.ndarray
    cn0_dbhz: np.ndarray
    sv_p_e: np.ndarray
    sv_v_e: np.ndarray
    sv_clock_m: np.ndarray
    sv_clock_drift_m_s: np.ndarray
    iono_model_m: np.ndarray
    tropo_model_m: np.ndarray
    elevation: np.ndarray
    azimuth: np.ndarray
    lock_time_s: np.ndarray

    def __post_init__(self) -> None:
        n = np.shape(self.t_s)[0] if np.ndim(self.t_s) == 1 else -1
        if n < 0:
            raise ValueError(f"t_s: expected 1-D, got shape {np.shape(self.t_s)}")
        for f in fields(self):
            if f.name in ("name", "t0_gps_s"):
                continue
            a = np.asarray(getattr(self, f.name))
            want = (n, 3) if f.name in ("sv_p_e", "sv_v_e") else (n,)
            if a.shape != want:
                raise ValueError(f"{f.name}: shape {a.shape}, expected {want}")
            if a.dtype.kind == "f" and not np.all(np.isfinite(a)):
                raise ValueError(f"{f.name}: non-finite value")
            object.__setattr__(self, f.name, _readonly(a))
        if n > 1:
            dt = np.diff(self.t_s)
            if np.any(dt < 0.0) or np.any((dt == 0.0) & (np.diff(self.sv_id) <= 0)):
                raise ValueError("t_s: rows not sorted by time and sv_id (or duplicated)")
        if not np.isfinite(self.t0_gps_s):
            raise ValueError("t0_gps_s: not finite")

    def __len__(self) -> int:
        return int(self.t_s.shape[0])

    def columns(self) -> dict[str, np.ndarray]:
        """The table as named 1-D columns (:data:`RAW_COLUMNS` order), for CSV writers."""
        out = {}
        for name in RAW_COLUMNS:
            if name.startswith("sv_") and name[3:-2] in ("x", "y", "z"):
                out[name] = self.sv_p_e[:, "xyz".index(name[3])]
            elif name.startswith("sv_v") and name.endswith("_m_s"):
                out[name] = self.sv_v_e[:, "xyz".index(name[4])]
            elif name in ("elevation_rad", "azimuth_rad"):
                out[name] = getattr(self, name[:-4])
            else:
                out[name] = getattr(self, name)
        return out

    @classmethod
    def from_columns(cls, columns: dict[str, np.ndarray], name: str,
                     t0_gps_s: float) -> RawObservations:
        """Inverse of :meth:`columns` (e.g. after reading ``raw.csv``)."""
        missing = [c for c in RAW_COLUMNS if c not in columns]
        if missing:
            raise ValueError(f"columns: missing {missing}")
        c = {k: np.asarray(v) for k, v in columns.items()}
        return cls(
            name=name, t0_gps_s=float(t0_gps_s), t_s=c["t_s"].astype(float),
            sv_id=c["sv_id"].astype(np.int64), pseudorange_m=c["pseudorange_m"],
            carrier_phase_cycles=c["carrier_phase_cycles"], doppler_hz=c["doppler_hz"],
            cn0_dbhz=c["cn0_dbhz"],
            sv_p_e=np.stack([c["sv_x_m"], c["sv_y_m"], c["sv_z_m"]], axis=-1),
            sv_v_e=np.stack([c["sv_vx_m_s"], c["sv_vy_m_s"], c["sv_vz_m_s"]], axis=-1),
            sv_clock_m=c["sv_clock_m"], sv_clock_drift_m_s=c["sv_clock_drift_m_s"],
            iono_model_m=c["iono_model_m"], tropo_model_m=c["tropo_model_m"],
            elevation=c["elevation_rad"], azimuth=c["azimuth_rad"],
            lock_time_s=c["lock_time_s"],
        )


@dataclass(frozen=True)
class GnssTruth:
    """Simulation truth of one receiver (never available from a real receiver).

    Epoch arrays (K,) follow ``ReceiverInput.t_s``; row arrays (N,) follow the rows of the
    matching :class:`RawObservations`.

    Attributes
    ----------
    t_s : (K,)
    clock_bias_m : (K,)
        Receiver clock bias c * dt_r, m.
    clock_drift_m_s : (K,)
        Its rate, m/s.
    num_visible : (K,) int
        Satellites tracked per epoch.
    ambiguity_cycles : (N,) int
        Integer carrier ambiguity of the row's pass.
    geometric_range_m : (N,)
        True light-time range |R3(w tau) p_sv_true(t_tx) - p_rx(t)|, m.
    ephemeris_range_m : (N,)
        ``geometric_range_m`` minus the range to the broadcast position ``sv_p_e``, m.
    sv_clock_error_m : (N,)
        True minus broadcast satellite clock, m (true c dt_sv = sv_clock_m + this).
    iono_m, tropo_m : (N,)
        True L1 ionospheric (group) and tropospheric delays, m.
    code_multipath_m, phase_multipath_m, code_noise_m : (N,)
        The receiver errors in the row, m.
    nlos_m : (N,)
        Excess path of a row tracked through a reflection (``nlos_prob``), m; 0 for a direct one.
    sky_t_s, sky_sv_id, sky_elevation, sky_azimuth, sky_tracked : (M,)
        The receiver's view of the almanac (what a u-blox UBX-NAV-SAT message reports, written
        to ``gnss0/sky.csv``): every healthy satellite above the cut-off at every epoch, its
        elevation and azimuth (rad) and whether it is tracked (in raw.csv). Not truth as such:
        a receiver knows it from the almanac and its approximate position.
    """

    t_s: np.ndarray
    clock_bias_m: np.ndarray
    clock_drift_m_s: np.ndarray
    num_visible: np.ndarray
    ambiguity_cycles: np.ndarray
    geometric_range_m: np.ndarray
    ephemeris_range_m: np.ndarray
    sv_clock_error_m: np.ndarray
    iono_m: np.ndarray
    tropo_m: np.ndarray
    code_multipath_m: np.ndarray
    phase_multipath_m: np.ndarray
    code_noise_m: np.ndarray
    nlos_m: np.ndarray = field(default_factory=lambda: np.zeros(0))
    sky_t_s: np.ndarray = field(default_factory=lambda: np.zeros(0))
    sky_sv_id: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=int))
    sky_elevation: np.ndarray = field(default_factory=lambda: np.zeros(0))
    sky_azimuth: np.ndarray = field(default_factory=lambda: np.zeros(0))
    sky_tracked: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=bool))

    def __post_init__(self) -> None:
        for f in fields(self):
            object.__setattr__(self, f.name, _readonly(getattr(self, f.name)))


@dataclass(frozen=True)
class SimulatedReceiver:
    """Output of :func:`simulate_gnss` for one receiver."""

    name: str
    raw: RawObservations
    truth: GnssTruth


# --------------------------------------------------------------------------------------------
# Simulation
# --------------------------------------------------------------------------------------------


def _rac_to_ecef(p: np.ndarray, v: np.ndarray, rac: np.ndarray) -> np.ndarray:
    r_hat = p / np.linalg.norm(p, axis=-1, keepdims=True)
    c = np.cross(p, v)
    c_hat = c / np.linalg.norm(c, axis=-1, keepdims=True)
    a_hat = np.cross(c_hat, r_hat)
    return rac[..., 0:1] * r_hat + rac[..., 1:2] * a_hat + rac[..., 2:3] * c_hat


def _gauss_markov_unit(rng: np.random.Generator, t_s: np.ndarray, tau: float,
                       shape: tuple[int, ...]) -> np.ndarray:
    """Unit-variance first-order Gauss-Markov samples at (possibly uneven) times, (K, *shape)."""
    K = t_s.shape[0]
    w = rng.standard_normal((K,) + shape)
    phi = np.exp(-np.diff(t_s) / tau)
    gain = np.sqrt(1.0 - phi**2)
    x = np.empty_like(w)
    x[0] = w[0]
    for k in range(1, K):  # O(K) recursion on (S, 2) slices: cheap, exact for uneven steps
        x[k] = phi[k - 1] * x[k - 1] + gain[k - 1] * w[k]
    return x


def _clock(rng: np.random.Generator, t_s: np.ndarray, p: ReceiverErrorParams):
    """Two-state receiver clock (bias m, drift m/s), exact discretisation of white noise."""
    q_b, q_d = p.clock_q()
    K = t_s.shape[0]
    b0 = rng.normal(0.0, p.clock_bias0_sigma_s * C_LIGHT)
    d0 = rng.normal(0.0, p.clock_drift0_sigma * C_LIGHT)
    z = rng.standard_normal((max(K - 1, 0), 2))
    dt = np.diff(t_s)
    q11 = q_b * dt + q_d * dt**3 / 3.0
    q12 = q_d * dt**2 / 2.0
    q22 = q_d * dt
    l11 = np.sqrt(q11)
    l21 = np.divide(q12, l11, out=np.zeros_like(q12), where=l11 > 0)
    l22 = np.sqrt(np.maximum(q22 - l21**2, 0.0))
    w_b = l11 * z[:, 0]
    w_d = l21 * z[:, 0] + l22 * z[:, 1]
    drift = d0 + np.concatenate([[0.0], np.cumsum(w_d)])
    bias = b0 + np.concatenate([[0.0], np.cumsum(drift[:-1] * dt + w_b)])
    return bias, drift


def simulate_receiver(
    almanac: Almanac,
    common: CommonErrors,
    receiver: ReceiverInput,
    t0_gps_s: float,
    origin: Origin,
    rng: np.random.Generator,
) -> tuple[RawObservations, GnssTruth]:
    """Simulate the raw observables of one receiver under a drawn set of common errors.

    Parameters
    ----------
    almanac : Almanac
        Satellites to simulate (the one ``common`` was drawn for; unhealthy ones are skipped).
    common : CommonErrors
        From :func:`draw_common_errors` (shared by all receivers of the flight).
    receiver : ReceiverInput
        Trajectory (K epochs), mask and error parameters.
    t0_gps_s : float
        GPS time of the flight start (s since the GPS epoch).
    origin : Origin
        Flight NED origin (the canyon mask lives in that frame).
    rng : numpy.random.Generator
        Source of the receiver's own errors.

    Returns
    -------
    raw : RawObservations
    truth : GnssTruth
    """
    if not np.array_equal(common.prn, almanac.prn):
        raise ValueError("common: drawn for a different almanac (PRN lists differ)")
    if not np.isfinite(t0_gps_s) or t0_gps_s < 0.0:
        raise ValueError(f"t0_gps_s: {t0_gps_s} is not a GPS time (s since 1980-01-06)")
    dt_alm = np.abs(t0_gps_s + receiver.t_s[[0, -1]] - np.median(almanac.toa_gps_s))
    if np.any(dt_alm > 4.0 * SECONDS_PER_WEEK):
        raise ValueError(f"t0_gps_s: flight is {dt_alm.max() / 86400.0:.0f} days from the "
                         "almanac's toa (> 4 weeks): use an almanac of the flight's epoch")
    prm = receiver.params
    healthy = np.flatnonzero(almanac.health == 0)
    healthy = healthy[np.argsort(almanac.prn[healthy])]
    alm = almanac.select(healthy)
    S = alm.n_sat
    t_s = receiver.t_s
    K = t_s.shape[0]
    t_gps = t0_gps_s + t_s  # (K,)
    p_r = receiver.p_e  # (K, 3)
    v_r = receiver.v_e

    common = common.select(healthy)

    def orbit_err(t_tx, p_b, v_b):
        return _rac_to_ecef(p_b, v_b, common.orbit_error_rac(t_tx))

    # Light-time iteration: tau = |R3(w tau) p_sv(t - tau) - p_r(t)| / c on the true orbit.
    tau = np.full((S, K), 0.075)
    for _ in range(_LIGHT_TIME_ITERATIONS):
        t_tx = t_gps[None, :] - tau
        p_b, v_b, _, _ = satellite_states(alm, t_tx)
        p_true = p_b + orbit_err(t_tx, p_b, v_b)
        tau = np.linalg.norm(rotate_earth(p_true, OMEGA_IE * tau) - p_r[None], axis=-1) / C_LIGHT
    t_tx = t_gps[None, :] - tau
    p_b, v_b, clk_s, clk_drift = satellite_states(alm, t_tx)
    theta = OMEGA_IE * tau
    p_true_rot = rotate_earth(p_b + orbit_err(t_tx, p_b, v_b), theta)
    p_brdc_rot = rotate_earth(p_b, theta)
    v_rot = rotate_earth(v_b, theta)

    # Work in (K, S) from here on.
    tr = lambda a: np.swapaxes(a, 0, 1)  # noqa: E731
    p_true_rot, p_brdc_rot, v_rot = tr(p_true_rot), tr(p_brdc_rot), tr(v_rot)
    t_tx, clk_s, clk_drift = t_tx.T, clk_s.T, clk_drift.T
    los_true = p_true_rot - p_r[:, None, :]
    rho_true = np.linalg.norm(los_true, axis=-1)
    u_true = los_true / rho_true[..., None]
    los_b = p_brdc_rot - p_r[:, None, :]
    rho_brdc = np.linalg.norm(los_b, axis=-1)

    lat_deg, lon_deg, h_r = ecef_to_geodetic(p_r)
    lat, lon = np.radians(lat_deg), np.radians(lon_deg)
    C_en = C_en_at(lat, lon)  # (K, 3, 3)
    los_n = np.einsum("kji,ksj->ksi", C_en, los_b)
    elevation = np.arctan2(-los_n[..., 2], np.hypot(los_n[..., 0], los_n[..., 1]))
    azimuth = np.mod(np.arctan2(los_n[..., 1], los_n[..., 0]), 2.0 * np.pi)

    p_n = ecef_to_ned(p_r, origin)
    blocking = receiver.mask.blocking_elevation(azimuth, p_n)
    los_clear = (elevation > blocking) & (elevation > 0.0)
    nlos_m = _nlos(receiver, prm, t_s, elevation, azimuth, p_n, los_clear, rng)
    visible = los_clear | (nlos_m > 0.0)  # tracked: directly or through a reflection

    # Signal power: elevation pattern, loss near an obstacle edge, fluctuation.
    margin = elevation - receiver.mask.obstruction_elevation(azimuth, p_n)
    edge = np.clip(1.0 - margin / np.radians(prm.cn0_edge_ramp_deg), 0.0, 1.0)
    cn0 = (cn0_model(elevation, prm) - prm.cn0_edge_loss_db * edge
           + prm.cn0_noise_db * rng.standard_normal((K, S)))
    cn0 = np.where(nlos_m > 0.0, cn0 - prm.nlos_cn0_loss_db, cn0)

    # Receiver clock.
    bias, drift = _clock(rng, t_s, prm)

    # Atmosphere (common fields, evaluated at this receiver's rays).
    cp = common.params
    tow = np.mod(t_gps, SECONDS_PER_WEEK)[:, None]
    lat_ipp, lon_ipp = pierce_point(lat[:, None], lon[:, None], elevation, azimuth,
                                    cp.iono_shell_height_m)
    iono_true = (common.iono_vertical_m(lat_ipp, lon_ipp, np.broadcast_to(t_gps[:, None],
                                                                          (K, S)))
                 * iono_obliquity(elevation, cp.iono_shell_height_m))
    iono_model = klobuchar_delay(lat[:, None], lon[:, None], elevation, azimuth, tow,
                                 alm.klobuchar_alpha, alm.klobuchar_beta)
    tropo_model = tropo_zenith_delay(h_r, lat)[:, None] * tropo_mapping(elevation)
    tropo_true = tropo_model * common.tropo_factor(t_gps)[:, None]

    # Satellite clock: broadcast (what the receiver applies) and truth.
    sv_clock_m = C_LIGHT * clk_s
    sv_clock_drift = C_LIGHT * clk_drift
    sv_clk_err = common.sv_clock_error_m(t_tx.T).T
    sv_clk_err_rate = common.sv_clock_error_rate_m_s(t_tx.T).T

    # Receiver errors.
    sin_el = np.sin(np.maximum(elevation, np.radians(3.0)))
    mp_unit = _gauss_markov_unit(rng, t_s, prm.multipath_tau_s, (S, 2))
    mp_code = prm.multipath_scale * prm.code_multipath_zenith_m / sin_el * mp_unit[..., 0]
    sig_mp_phase = np.minimum(prm.multipath_scale * prm.phase_multipath_zenith_m / sin_el,
                              LAMBDA_L1 / 8.0)
    mp_phase = sig_mp_phase * mp_unit[..., 1]
    n_code = code_noise_sigma(cn0, prm) * rng.standard_normal((K, S))
    n_phase = phase_noise_sigma(cn0, prm) * rng.standard_normal((K, S))
    n_dopp = doppler_noise_sigma(cn0, prm) * rng.standard_normal((K, S))

    # Observables.
    clock_terms = bias[:, None] - (sv_clock_m + sv_clk_err)
    pseudorange = rho_true + clock_terms + iono_true + tropo_true + mp_code + n_code + nlos_m
    phase_m = rho_true + clock_terms - iono_true + tropo_true + mp_phase + n_phase + nlos_m

    # Range rate including the transmit-time and frame-rotation derivatives (first order in
    # rho_dot / c); users may drop those (< 1 cm/s) and use u . (v_sv - v_rx).
    a_vec = v_rot
    b_vec = np.stack([p_true_rot[..., 1], -p_true_rot[..., 0],
                      np.zeros_like(rho_true)], axis=-1)
    num = np.einsum("ksi,ksi->ks", u_true, a_vec - v_r[:, None, :])
    den = 1.0 + (np.einsum("ksi,ksi->ks", u_true, a_vec)
                 - OMEGA_IE * np.einsum("ksi,ksi->ks", u_true, b_vec)) / C_LIGHT
    rho_dot = num / den
    prr = rho_dot + drift[:, None] - (sv_clock_drift + sv_clk_err_rate)
    doppler = -prr / LAMBDA_L1 + n_dopp

    # Integer ambiguity per continuous pass, lock time.
    start = visible.copy()
    start[1:] &= ~visible[:-1]
    n_pass = int(start.sum())
    m = int(prm.ambiguity_max_cycles)
    ints = rng.integers(-m, m + 1, size=n_pass)
    amb_start = np.zeros((K, S), dtype=np.int64)
    amb_start[start] = ints  # boolean assignment fills in row-major (epoch, sat) order
    last = np.where(start, np.arange(K)[:, None], -1)
    last = np.maximum.accumulate(last, axis=0)
    cols = np.broadcast_to(np.arange(S), (K, S))
    safe = np.maximum(last, 0)
    ambiguity = amb_start[safe, cols]
    lock_time = t_s[:, None] - t_s[safe]
    carrier = phase_m / LAMBDA_L1 + ambiguity

    kk, ss = np.nonzero(visible)
    raw = RawObservations(
        name=receiver.name, t0_gps_s=float(t0_gps_s), t_s=t_s[kk], sv_id=alm.prn[ss],
        pseudorange_m=pseudorange[kk, ss], carrier_phase_cycles=carrier[kk, ss],
        doppler_hz=doppler[kk, ss], cn0_dbhz=cn0[kk, ss], sv_p_e=p_brdc_rot[kk, ss],
        sv_v_e=v_rot[kk, ss], sv_clock_m=sv_clock_m[kk, ss],
        sv_clock_drift_m_s=sv_clock_drift[kk, ss], iono_model_m=iono_model[kk, ss],
        tropo_model_m=tropo_model[kk, ss], elevation=elevation[kk, ss],
        azimuth=azimuth[kk, ss], lock_time_s=lock_time[kk, ss],
    )
    truth = GnssTruth(
        t_s=t_s, clock_bias_m=bias, clock_drift_m_s=drift,
        num_visible=visible.sum(axis=1), ambiguity_cycles=ambiguity[kk, ss],
        geometric_range_m=rho_true[kk, ss],
        ephemeris_range_m=(rho_true - rho_brdc)[kk, ss],
        sv_clock_error_m=sv_clk_err[kk, ss], iono_m=iono_true[kk, ss],
        tropo_m=tropo_true[kk, ss], code_multipath_m=mp_code[kk, ss],
        phase_multipath_m=mp_phase[kk, ss], code_noise_m=n_code[kk, ss], nlos_m=nlos_m[kk, ss],
        **_sky(t_s, alm.prn, elevation, azimuth, visible, receiver.mask.elevation_mask_deg),
    )
    return raw, truth


def _nlos(receiver, prm, t_s, elevation, azimuth, p_n, los_clear, rng) -> np.ndarray:
    """Excess path of the satellites tracked through a reflection, m, (K, S); 0 elsewhere
    (``ReceiverErrorParams.nlos_prob``)."""
    K, S = elevation.shape
    out = np.zeros((K, S))
    mask = receiver.mask
    if prm.nlos_prob <= 0.0 or not isinstance(mask, CanyonMask):
        return out
    hidden = ~los_clear & (elevation > np.radians(mask.elevation_mask_deg))
    child = np.random.default_rng(rng.bit_generator.seed_seq.spawn(1)[0])
    dt = float(np.median(np.diff(t_s))) if K > 1 else 1.0
    p_leave = min(dt / prm.nlos_episode_s, 1.0)
    p_enter = min(p_leave * prm.nlos_prob / (1.0 - prm.nlos_prob), 1.0)
    state = child.random(S) < prm.nlos_prob
    u = child.random((K, S))
    on = np.empty((K, S), dtype=bool)
    for k in range(K):
        if k:
            state = np.where(state, u[k] >= p_leave, u[k] < p_enter)
        on[k] = state
    axis = np.radians(mask.axis_azimuth_deg)
    s = -p_n[:, 0] * np.sin(axis) + p_n[:, 1] * np.cos(axis)
    sin_rel = np.sin(azimuth - axis)
    half = 0.5 * mask.width_m
    # the reflecting wall is the one on the far side from the satellite
    d = np.maximum(np.where(sin_rel > 0.0, half + s[:, None], half - s[:, None]), 0.0)
    excess = 2.0 * d * np.cos(elevation) * np.abs(sin_rel)
    return np.where(hidden & on, np.maximum(excess, 0.05), 0.0)


def _sky(t_s, prn, elevation, azimuth, visible, cutoff_deg: float) -> dict:
    """The almanac view of :class:`GnssTruth` (``sky_*``): satellites above the cut-off."""
    kk, ss = np.nonzero(elevation > np.radians(cutoff_deg))
    return {"sky_t_s": t_s[kk], "sky_sv_id": prn[ss], "sky_elevation": elevation[kk, ss],
            "sky_azimuth": azimuth[kk, ss], "sky_tracked": visible[kk, ss]}


def simulate_gnss(
    almanac: Almanac,
    receivers: Sequence[ReceiverInput],
    t0_gps_s: float,
    origin: Origin,
    rng: np.random.Generator,
    constellation: ConstellationErrorParams | None = None,
) -> list[SimulatedReceiver]:
    """Simulate several receivers of one flight under one sky.

    The common errors are drawn first, then each receiver from its own child generator
    (``rng.spawn``), so adding a receiver does not change the others' errors.

    Parameters
    ----------
    almanac : Almanac
    receivers : sequence of ReceiverInput
        Unique names.
    t0_gps_s : float
        GPS time of flight start, s since the GPS epoch.
    origin : Origin
        Flight NED origin.
    rng : numpy.random.Generator
    constellation : ConstellationErrorParams, optional

    Returns
    -------
    list of SimulatedReceiver
        In the order of ``receivers``.
    """
    names = [r.name for r in receivers]
    if len(set(names)) != len(names):
        raise ValueError(f"receivers: duplicate names {names}")
    children = rng.spawn(len(receivers) + 1)
    common = draw_common_errors(almanac, children[0], constellation)
    out = []
    for rec, child in zip(receivers, children[1:]):
        raw, truth = simulate_receiver(almanac, common, rec, t0_gps_s, origin, child)
        out.append(SimulatedReceiver(name=rec.name, raw=raw, truth=truth))
    return out
