"""Architecture 2 — the father/son EKF: a son in a GNSS-challenged canyon navigates with its IMU,
the father's broadcast position + the son→father camera LOS, a few pseudoranges and a barometer.

The son runs the shared error-state EKF of :mod:`filters.errorstate` with the layout
``StateLayout.with_clock(blocks)`` (δp, δv, δθ in NED, gyro and accelerometer biases, receiver
clock bias and drift, then the Gauss–Markov blocks of the near-constant errors: the father's
broadcast bias, the baro and magnetometer biases, the common iono/tropo model residuals and one
range bias per tracked satellite) and these measurements, each χ²-gated with counted rejections
(``docs/son.md`` describes the models and gives the measured figures):

- **Pseudoranges** (:func:`build_pseudoranges`, model :func:`filters.models.pseudorange.
  pseudorange`): tightly coupled, from whichever satellites ``gnss0/raw.csv`` lists at an epoch
  (0…N). ``max_pr = K`` keeps at most K per epoch: for K ≥ 2 the subset with the **smallest
  position variance** of its weighted geometry (rows ``[u_i, 1]/σ_i`` with a weak prior on
  position and clock, :func:`_best_geometry`), for K = 1 (or ``select="elevation"``) the
  highest elevations (ties by sv id). In a north–south street the visible satellites are the
  high ones and those along the axis; the highest two are often on the *same* side of the
  street, whose difference (the clock cancels) carries no cross-street information, which is
  exactly the direction the LOS to a father ahead along the street does not give either.
  The satellite position is at
  transmit time in the ECEF frame of that time; the model applies the Earth-rotation (Sagnac)
  correction (``tests/coopnav/test_estimation_son.py`` checks that the residuals at the true
  position and clock are at the level of the simulator's errors). The **Doppler** of the same
  satellites (:mod:`filters.models.doppler`) measures the son's velocity along them. A signal
  whose C/N0 is more than ``nlos_cn0_db`` below the antenna's open-sky profile is taken for a
  reflection (:func:`reflected_signals`) and not used; neither is the receiver's fix of its
  epoch (:func:`_fixes_without_reflections`: it is made of that range too).
- **Son→father LOS** (:func:`build_father_los`, model :func:`filters.models.los.father_los`):
  the camera LOS of a frame against the father's broadcast position *at the frame's exposure
  time*. Broadcasts are referenced by their **validity** time ``valid_t_ns`` (never by their
  arrival): the father's position at the exposure is the cubic Hermite interpolation, with the
  broadcast velocities, between the two broadcasts whose validity times bracket it (gap ≤
  ``max_interp_gap_s``), else the extrapolation with its velocity of the nearest one (≤
  ``max_extrap_s``); frames without either are counted (``no_father``). Frames are 0.5 s off
  the 1 Hz broadcasts in the canyon preset, so taking "the LOS of the frame nearest to the
  validity time" instead would misplace the father by 0.5 s × its speed (~1 m, ~10 mrad at
  100 m): the interpolation is the sound option (its error is a few cm). The measurement can
  only be formed once the later broadcast has arrived; the filter applies it at the exposure
  time by re-propagating from a snapshot (``max_lag``). ``R`` = the pixel covariance through
  the camera model + the mount residual + the father's broadcast covariance (and the
  interpolation error) through the geometry.
- **Barometric altitude** (:func:`build_baro`), averaged to ``rate_hz``, datum = the origin's
  ellipsoidal height (the offset is part of the baro's bias).
- **Magnetometer heading** (:func:`coopnav.estimation.common.mag_headings`), 6° disturbance
  (the canyon walls) with its correlation time.
- **Shadow matching** (:func:`build_shadow`, model :func:`filters.models.shadow.shadow_match`;
  on when the flight has a city model ``map.yaml`` and the receiver's sky view
  ``gnss0/sky.csv``): the satellites used at an epoch and those of the almanac the receiver does
  not track bound the son's offset across the street, independently of its heading; a
  moment-matched pseudo-measurement of that offset, applied when the pattern contradicts the
  filter.
- **GNSS fix** (a switch, off by default): at epochs with ≥ 4 satellites the receiver's fix
  replaces that epoch's pseudoranges (they are the same information: using both would count it
  twice).

Correlated errors. The errors that dominate are nearly constant over a flight: satellite
orbit/clock and the residual of the broadcast ionosphere model in the pseudoranges, the father's
own GNSS error in its broadcast, the barometer's offset, the magnetic disturbance. A filter that
takes them as white averages them away and reports a σ far below the true error. They are
**states** (:class:`filters.errorstate.GaussMarkovBlock`; switches ``los.bias_state``,
``baro.bias_state``, ``pr.bias_states``, ``mag_bias_state``), so that the LOS keeps the
relative information of the father's motion (only the father's fast receiver noise is in its
``R``); the father's bias starts correlated with the son's common iono state through the
father's own geometry (:func:`father_iono_gain`). With a switch off, the term enters ``R``
multiplied by :func:`memory_inflation` — the correlation-time inflation of
:func:`coopnav.estimation.common.correlation_inflation` capped at the filter's memory
``memory_s`` (the number of samples it effectively averages): averaging ``N`` samples of
variance ``N σ_b²`` gives back ``σ_b²``, the variance of a bias. The fast correlated errors
(multipath, the camera mount) keep that inflation.

Initialisation (:func:`initial_son_state`). From the first GNSS fix (without a reflection) if
the son has one within ``fix_wait_s`` of the start; otherwise (the canyon's usual case: its first fix may come
minutes later) from the father: at the first frame with a father position, the son's camera is
at ``p_father − r·d_n`` along the LOS direction ``d_n = C_nb C_bc u_c`` (AHRS attitude), the
range ``r`` from the height difference with the barometer; the covariance is the linearised
one of all inputs (father covariance, barometer, AHRS tilt and heading, LOS), with the
position–attitude cross-covariance (a heading error swings the son around the father). The
velocity starts at zero (σ ``vel_sigma_mps``). The clock bias comes from the first epoch's
pseudoranges at that position and its drift from their Doppler.

Configurations (:data:`CONFIGS`; :func:`parse_config` reads the names): ``ins`` (IMU only
after the initialisation), ``ins+prK`` (IMU + baro + magnetometer + at most K pseudoranges),
``ins+los+prK`` (the same + the father LOS) and ``gnss-ins`` (the same flight with the full
sky: all pseudoranges + baro + magnetometer, no LOS). ``gnss-ins`` needs the flight with the
son's mask switched to an elevation mask: :func:`full_sky_flight` re-simulates it from the
flight's scenario and seed (the same seed gives the same trajectory and IMU, which it checks
sample for sample).

Figures of merit (:func:`run_son`): ``pos_rmse_m, horiz_rmse_m, vert_rmse_m, pos_max_m`` (body
origin, from ``converge_s`` after the flight start), ``nees_mean`` and ``nees_in_95_pct`` of the
**position** (χ²(3); the attitude NEES is ``nees_att_mean``), ``los_used, los_rejected,
pr_used`` (and ``pr_rejected``, ``pr_available``), ``runtime_s`` and ``realtime_factor``.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field, fields, replace
from pathlib import Path

import numpy as np

from coopnav.estimation.common import InitConfig, MagConfig, Stopwatch, correlation_inflation

__all__ = [
    "CONFIGS",
    "METHODS",
    "SUMMARY_KEYS",
    "NO_STATES",
    "LEGACY",
    "PrConfig",
    "FatherLosConfig",
    "BaroConfig",
    "SonInitConfig",
    "ShadowConfig",
    "SonConfig",
    "parse_config",
    "config_from_options",
    "memory_inflation",
    "FatherBroadcasts",
    "read_father_broadcasts",
    "father_position_at",
    "PrBuild",
    "build_pseudoranges",
    "ShadowBuild",
    "build_shadow",
    "LosBuild",
    "build_father_los",
    "build_baro",
    "initial_son_state",
    "father_iono_gain",
    "baro_bias_model",
    "SonInputs",
    "son_inputs",
    "SonRun",
    "run_son",
    "full_sky_flight",
    "MonteCarlo",
    "monte_carlo",
    "estimate",
    "compare",
    "add_arguments",
    "estimate_from_args",
    "compare_from_args",
]

#: estimation methods of this case
METHODS: tuple[str, ...] = ("ekf",)
#: methods run by another module with the same inputs (the GTSAM factor graph)
EXTERNAL_METHODS: dict[str, str] = {"isam2": "coopnav.estimation.graph", "batch": "coopnav.estimation.graph"}


def _external(method: str):
    from coopnav.estimation.chief import _external as chief_external

    return chief_external(method)

#: figures of merit of every son summary (issue 6; stable keys)
SUMMARY_KEYS: tuple[str, ...] = ("pos_rmse_m", "horiz_rmse_m", "vert_rmse_m", "pos_max_m", "nees_mean",
                                 "nees_in_95_pct", "los_used", "los_rejected", "pr_used", "runtime_s",
                                 "realtime_factor")

_CONFIG_RE = re.compile(r"^ins(?P<los>\+los)?\+pr(?P<k>\d+|all)$")


def parse_config(name: str) -> dict:
    """Read a configuration name.

    ``ins`` → IMU only; ``ins+prK`` / ``ins+los+prK`` (K an integer ≥ 0 or ``all``) → IMU +
    baro + magnetometer + at most K pseudoranges + shadow matching (+ the father LOS);
    ``gnss-ins`` → all pseudoranges + baro + magnetometer on the full-sky flight.

    Parameters
    ----------
    name : str

    Returns
    -------
    dict
        ``los`` (bool), ``max_pr`` (int or None = all), ``baro``, ``mag``, ``shadow`` (shadow
        matching when the flight allows it; the full-sky twin has no walls), ``full_sky``
        (bool).

    Raises
    ------
    ValueError
        An unknown name (naming ``config``).
    """
    if not isinstance(name, str):
        raise ValueError(f"config: expected a str, got {type(name).__name__}")
    if name == "ins":
        return {"los": False, "max_pr": 0, "baro": False, "mag": False, "shadow": False, "full_sky": False}
    if name == "gnss-ins":
        return {"los": False, "max_pr": None, "baro": True, "mag": True, "shadow": False, "full_sky": True}
    m = _CONFIG_RE.match(name)
    if m is None:
        raise ValueError(f"config: expected 'ins', 'gnss-ins', 'ins+prK' or 'ins+los+prK' (K = 0, 1, … or "
                         f"'all'), got {name!r}")
    k = None if m["k"] == "all" else int(m["k"])
    return {"los": m["los"] is not None, "max_pr": k, "baro": True, "mag": True, "shadow": True, "full_sky": False}


#: configuration name → its switches (:func:`parse_config`), the rows of ``coopnav compare``
#: :meth:`SonConfig.from_name` overrides that give the filter of the first design (and of the
#: factor graph, :func:`coopnav.estimation.graph.run_son`): near-constant errors as
#: memory-inflated noise, no Doppler, no Gauss–Markov bias states (docs/son.md).
#: :meth:`SonConfig.replace_flat` overrides that turn off the Gauss–Markov states: the
#: near-constant errors go back into the measurement noise, memory-inflated. The factor graph
#: (:func:`coopnav.estimation.graph.run_son`) solves this model (with the Doppler).
NO_STATES: dict = {"los_bias_state": False, "baro_bias_state": False, "pr_bias_states": False,
                   "mag_bias_state": False}
#: The previous design of the filter (:data:`NO_STATES`, no Doppler, its Klobuchar residual
#: figure), the benchmarks' peer.
LEGACY: dict = {**NO_STATES, "pr_doppler": False, "pr_iono_frac": 0.5, "shadow_enabled": False}

CONFIGS: dict[str, dict] = {
    name: parse_config(name)
    for name in ("ins", *(f"ins+pr{k}" for k in range(5)), *(f"ins+los+pr{k}" for k in range(5)), "gnss-ins")
}


def memory_inflation(dt: float, tau: float | None, memory_s: float) -> float:
    """Variance factor for an error of correlation time ``tau`` sampled every ``dt`` by a filter
    that averages about ``memory_s`` of data.

    ``min(correlation_inflation(dt, tau), max(1, memory_s/dt))``: a slowly varying error
    (τ ≫ memory) is a bias for the filter, and ``N = memory_s/dt`` samples of variance ``N σ²``
    average to ``σ²``; a fast one (τ ≪ memory) gets the correlation factor ``(1 + ρ)/(1 − ρ)``.

    Parameters
    ----------
    dt : float
        Sampling interval, s (> 0).
    tau : float or None
        Correlation time, s; None or ``inf`` = constant (a bias); 0 = white.
    memory_s : float
        The filter's memory, s (≥ 0).

    Returns
    -------
    float
        ≥ 1.
    """
    if not (math.isfinite(dt) and dt > 0.0):
        raise ValueError(f"dt: must be > 0 s, got {dt!r}")
    if not (math.isfinite(memory_s) and memory_s >= 0.0):
        raise ValueError(f"memory_s: must be >= 0 s, got {memory_s!r}")
    cap = max(1.0, memory_s / dt)
    if tau is None or tau == math.inf:
        return cap
    return min(correlation_inflation(dt, tau), cap)


def _check_nonneg(obj, names) -> None:
    for name in names:
        v = getattr(obj, name)
        if not (isinstance(v, int | float) and math.isfinite(v) and v >= 0.0):
            raise ValueError(f"{name}: must be a finite number >= 0, got {v!r}")


def _check_pos(obj, names) -> None:
    for name in names:
        v = getattr(obj, name)
        if not (isinstance(v, int | float) and math.isfinite(v) and v > 0.0):
            raise ValueError(f"{name}: must be a finite number > 0, got {v!r}")


# ---------------------------------------------------------------------------------- configs


@dataclass(frozen=True)
class PrConfig:
    """Which pseudoranges are used and their noise.

    The 1σ of a pseudorange at elevation ``el`` combines white noise ``sigma_white_m/sin el``,
    multipath ``multipath_zenith_m/sin el`` (Gauss–Markov, ``multipath_tau_s``) and the
    near-constant errors: signal in space ``sisre_m``, the residual of the broadcast
    ionosphere (``iono_frac`` × ``iono_model``) and troposphere (``tropo_frac`` ×
    ``tropo_model``). The correlated terms are inflated with :func:`memory_inflation`.

    Attributes
    ----------
    max_pr : int or None
        At most this many per epoch; None = all.
    sigma_white_m : float or None
        Zenith white noise, m; None → ``pseudorange_noise_std`` of ``gnss0/sensor.yaml``.
    multipath_zenith_m : float
        Code multipath at zenith, m (0.4: twice an open-sky patch antenna, for the walls).
    multipath_tau_s : float
        Its correlation time, s.
    sisre_m : float
        Broadcast orbit + clock range error, m (GPS: 0.5–0.7 m RMS).
    iono_frac : float
        Residual of the Klobuchar model, as a fraction of the modelled delay (its design figure:
        ~50 % RMS of the true delay, i.e. ~70 % of the modelled one — the single-point
        solver's ``iono_fraction``).
    tropo_frac : float
        Residual of the troposphere model, fraction of the modelled delay.
    memory_s : float
        The filter's memory for the near-constant errors, s.
    min_elevation_deg : float
        Satellites below are not used, deg.
    select : {"geometry", "elevation"}
        How the K are chosen (see the module docstring).
    select_prior_pos_m, select_prior_clock_m : float
        The weak prior of the geometry criterion, m.
    select_axes : {"3d", "horizontal"}
        What the geometry criterion minimises: the position variance in 3-D (the default: the
        figure of merit is the 3-D error) or in N, E only (the first design; 1–2 % larger 3-D
        RMSE on ten canyon flights, docs/son.md).
    bias_states : bool
        The near-constant errors (SISRE, iono and tropo residuals) of every satellite the son
        tracks are Gauss–Markov states of the filter (one per satellite, σ the satellite's
        largest such error over the flight, ``bias_tau_s``), not memory-inflated noise
        (:func:`run_son`; the builder then leaves them out of σ).
    bias_tau_s : float
        Their correlation time, s (the simulator's orbit/clock errors vary over 1–4 h, the
        iono field over ~1 h; the geometry of one satellite changes slowly).
    common_atmosphere : bool
        With ``bias_states``: the iono and tropo model residuals are two states common to all
        satellites (relative errors ``iono_frac``, ``tropo_frac`` of the model delays,
        :data:`filters.models.pseudorange.IONO_SCALE`), the per-satellite states keep SISRE
        and ``iono_indep_frac`` of the iono delay (the residual's spatial variation between
        pierce points). Off: all three in the per-satellite states, as if independent.
    iono_indep_frac : float
        Satellite-specific part of the iono residual, fraction of the model delay (the
        simulator's iono field varies by ~20 % × 1.7 between pierce points hundreds of km
        apart; 0.45 also covers the obliquity mismatch between the true and model delays).
    doppler : bool
        Also use the Doppler (pseudorange rate, :mod:`filters.models.doppler`) of the same
        satellites: it measures the son's velocity along them.
    doppler_sigma_45_mps : float
        Pseudorange-rate noise at 45 dB-Hz, m/s, scaled by ``10^((45 − C/N0)/20)`` (the
        receiver's FLL; 0.03 m/s is the solver's and the LEA-6 class figure).
    doppler_floor_mps : float
        Added in quadrature, m/s: carrier multipath rate, broadcast clock-drift error, the
        neglected earth-rate lever-arm term.
    nlos_cn0_db : float
        C/N0 test for reflected (non-line-of-sight) signals, dB; 0 = off. A tracked signal
        whose C/N0 is more than this below the antenna's open-sky profile at its elevation
        (``cn0_zenith_dbhz``/``cn0_horizon_dbhz`` of ``gnss0/sensor.yaml``,
        :func:`filters.models.pseudorange.open_sky_cn0`) is taken for a reflection: its
        pseudorange and Doppler are not used, the ``K`` are chosen among the others, and
        shadow matching counts its satellite as hidden. A direct signal loses up to a few dB
        near a wall's edge (the simulator: 6 dB, 1 dB of fluctuation) and a reflection
        5–15 dB more than that (Groves, *Principles of GNSS, Inertial, and Multisensor
        Integrated Navigation Systems*, 2nd ed. 2013, §9.4.4.2 and §10.6.1: C/N0-based NLOS
        detection); 10 dB sits between the two. A flight whose sensor.yaml lacks the profile
        runs without the test (``PrBuild.cn0_test``).
    """

    max_pr: int | None = None
    sigma_white_m: float | None = None
    multipath_zenith_m: float = 0.4
    multipath_tau_s: float = 15.0
    sisre_m: float = 0.6
    iono_frac: float = 0.7
    tropo_frac: float = 0.1
    memory_s: float = 20.0
    min_elevation_deg: float = 5.0
    select: str = "geometry"
    select_prior_pos_m: float = 10.0
    select_prior_clock_m: float = 3.0
    select_axes: str = "3d"
    bias_states: bool = True
    bias_tau_s: float = 1800.0
    common_atmosphere: bool = True
    iono_indep_frac: float = 0.45
    doppler: bool = True
    doppler_sigma_45_mps: float = 0.03
    doppler_floor_mps: float = 0.02
    nlos_cn0_db: float = 10.0

    def __post_init__(self) -> None:
        _check_pos(self, ("bias_tau_s", "doppler_sigma_45_mps", "doppler_floor_mps"))
        _check_nonneg(self, ("nlos_cn0_db",))
        _check_nonneg(self, ("iono_indep_frac",))
        if self.max_pr is not None and (isinstance(self.max_pr, bool) or not isinstance(self.max_pr, int)
                                        or self.max_pr < 0):
            raise ValueError(f"max_pseudoranges: must be an integer >= 0 or None (all), got {self.max_pr!r}")
        if self.sigma_white_m is not None:
            _check_pos(self, ("sigma_white_m",))
        _check_nonneg(self, ("multipath_zenith_m", "multipath_tau_s", "sisre_m", "iono_frac", "tropo_frac",
                             "memory_s"))
        if self.select not in ("geometry", "elevation"):
            raise ValueError(f"select: expected 'geometry' or 'elevation', got {self.select!r}")
        if self.select_axes not in ("3d", "horizontal"):
            raise ValueError(f"select_axes: expected '3d' or 'horizontal', got {self.select_axes!r}")
        _check_pos(self, ("select_prior_pos_m", "select_prior_clock_m"))
        if not (math.isfinite(self.min_elevation_deg) and -90.0 <= self.min_elevation_deg < 90.0):
            raise ValueError(f"min_elevation_deg: must be in [-90, 90), got {self.min_elevation_deg!r}")


@dataclass(frozen=True)
class FatherLosConfig:
    """How son→father LOS measurements are made.

    Attributes
    ----------
    source : {"truth", "vision", "none"}
        ``truth``: label centroid + Gaussian pixel noise; ``vision``: ``results/track.csv``.
    pixel_sigma_px : float
        σ of the pixel noise added to the labels (truth source), px.
    seed : int
        Seed of that noise.
    min_visible_fraction : float
        Truth source: frames whose father is less visible are skipped.
    mount_sigma_deg : float
        Residual camera misalignment after calibration, 1σ per axis, deg (inflated with the
        memory: a constant error).
    time_sigma_s : float
        1σ of the frame stamp's error after the nominal offset, s.
    max_interp_gap_s : float
        Longest gap between two broadcasts interpolated across, s (5.5: four lost 1-Hz
        messages; the cubic's error bound ``a h²/16`` is then 0.95 m at 0.5 m/s², in ``R``).
        With 30 % drop-outs, gaps of 2–4 s are frequent and every bridged one keeps a LOS in
        the first minute, while the heading converges.
    max_extrap_s : float
        Longest extrapolation from the nearest broadcast, s.
    father_vel_sigma : float
        1σ of the broadcast velocity per axis, m/s (the link carries no velocity covariance).
    father_accel_sigma : float
        1σ of the father's acceleration per axis, m/s² (bounds the interpolation error).
    father_tilt_sigma_deg : float
        Father's tilt 1σ, deg, for its antenna lever arm (its attitude is not broadcast).
    father_tau_s : float or None
        Correlation time of the father's broadcast position error, s (None: a bias over the
        flight; GNSS errors vary over hours).
    memory_s : float
        The filter's memory for that error, s.
    bias_state : bool
        The father's broadcast position error is split into a slow part, three Gauss–Markov
        states of the son's filter (NED, σ = the broadcast σ, ``bias_tau_s``), and a fast part
        (the father's receiver code noise and multipath, ``fast_fraction`` of the broadcast σ),
        white in ``R``. Off: the whole broadcast covariance, memory-inflated, goes into ``R``.
    bias_tau_s : float
        Correlation time of the slow part, s.
    fast_fraction : float
        σ of the fast part as a fraction of the broadcast σ (the solver's error model: code
        noise ~0.26 m + multipath 0.2 m/sin el per satellite against SISRE 0.7 m + 70 % of
        the Klobuchar delay; measured on the simulator: 0.35–0.45).
    fast_inflation : float
        Variance factor on the fast part for its multipath share (τ 15 s, correlated over a
        few frames).
    iono_coupling : bool
        With the son's common iono state (``PrConfig.common_atmosphere``): the father's fix
        carries the same broadcast-iono residual ``k_iono``, through its own geometry — its
        slow error is ``g_f k_iono + b_f'`` with ``g_f`` the father's weighted least-squares
        response to ``k_iono × iono_model`` on every satellite it tracks (:func:`father_iono_gain`;
        the satellites' elevations, azimuths and Klobuchar delays at the father, which the son
        can compute from the broadcast ephemerides: read from ``<father>/gnss0/raw.csv``,
        never its measurements). The filter starts with that cross-covariance.
    bias_sigma_scale : float
        The slow part's σ over the broadcast σ: the father's receiver reports the σ of its
        solver's error model, which its actual error exceeds on some flights (measured on the
        simulator over 8 tuning flights: RMS error / reported σ up to 2.0 on one axis; the
        broadcast-iono residual has the same sign on every satellite, which the solver's
        partly correlated model does not fully capture).
    """

    source: str = "truth"
    pixel_sigma_px: float = 0.5
    seed: int = 0
    min_visible_fraction: float = 0.95
    mount_sigma_deg: float = 0.02
    time_sigma_s: float = 1.2e-3
    max_interp_gap_s: float = 5.5
    max_extrap_s: float = 2.5
    father_vel_sigma: float = 0.2
    father_accel_sigma: float = 0.5
    father_tilt_sigma_deg: float = 5.0
    father_tau_s: float | None = None
    memory_s: float = 20.0
    bias_state: bool = True
    bias_tau_s: float = 600.0
    fast_fraction: float = 0.4
    fast_inflation: float = 2.0
    bias_sigma_scale: float = 1.5
    iono_coupling: bool = True

    def __post_init__(self) -> None:
        _check_pos(self, ("bias_tau_s", "fast_fraction", "fast_inflation", "bias_sigma_scale"))
        if self.source not in ("truth", "vision", "none"):
            raise ValueError(f"los: expected 'truth', 'vision' or 'none', got {self.source!r}")
        _check_pos(self, ("pixel_sigma_px", "max_interp_gap_s", "father_vel_sigma"))
        _check_nonneg(self, ("mount_sigma_deg", "time_sigma_s", "max_extrap_s", "father_accel_sigma",
                             "father_tilt_sigma_deg", "memory_s"))
        if not 0.0 <= self.min_visible_fraction <= 1.0:
            raise ValueError(f"min_visible_fraction: must be in [0, 1], got {self.min_visible_fraction!r}")
        if self.father_tau_s is not None:
            _check_nonneg(self, ("father_tau_s",))


@dataclass(frozen=True)
class BaroConfig:
    """Barometric altitude measurements.

    Attributes
    ----------
    rate_hz : float
        Measurements per second (each the mean of the samples in its window).
    sigma_white_m, bias_sigma_m : float or None
        White noise and bias 1σ, m; None → ``altitude_noise_std`` / ``altitude_bias_sigma`` of
        ``baro0/sensor.yaml`` (bias default 3 m when absent).
    bias_tau_s : float or None
        Bias correlation time, s; None → ``altitude_bias_tau_s`` of the sensor.yaml, else a
        constant.
    memory_s : float
        The filter's memory for the bias, s.
    bias_state : bool
        The bias is a Gauss–Markov state of the filter (σ ``bias_sigma_m``, τ ``bias_tau_s``,
        a constant without one) instead of memory-inflated noise.
    """

    rate_hz: float = 1.0
    sigma_white_m: float | None = None
    bias_sigma_m: float | None = None
    bias_tau_s: float | None = None
    memory_s: float = 20.0
    bias_state: bool = True

    def __post_init__(self) -> None:
        _check_pos(self, ("rate_hz",))
        if self.rate_hz > 100.0:
            raise ValueError(f"baro.rate_hz: must be <= 100 Hz, got {self.rate_hz!r}")
        for name in ("sigma_white_m", "bias_sigma_m", "bias_tau_s"):
            if getattr(self, name) is not None:
                _check_nonneg(self, (name,))
        _check_nonneg(self, ("memory_s",))


@dataclass(frozen=True)
class ShadowConfig:
    """Shadow matching (:mod:`filters.models.shadow`): the satellites the son tracks and those
    it does not, against the flight's city model (``map.yaml``) and sky view
    (``gnss0/sky.csv``), bound its position across the street.

    At an epoch, the satellites whose pseudoranges the filter uses are *tracked*, the almanac's
    satellites above the cut-off that the receiver does not track are *not tracked*, and a
    satellite the receiver tracks but a ``K``-pseudorange configuration leaves out is not used
    at all (neither: that configuration stands for a receiver that sees only K).

    Attributes
    ----------
    enabled : bool
        Use it when the flight has both files (a flight without them runs without it).
    sigma_edge_deg : float
        Blur of the wall's edge (diffraction, antenna pattern), 1σ, deg.
    outlier_prob : float
        Probability that a satellite is tracked or lost against the geometry.
    apply_above : float
        Apply an epoch only when the pattern rules out more than this share of the filter's
        prior (:func:`filters.models.shadow.shadow_match`).
    shrink_floor : float
        Smallest posterior/prior variance ratio of one epoch when the prior is already tighter
        than the constraint alone.
    min_gain : float
        An epoch whose posterior is not tighter than ``min_gain`` × the prior is not applied.
    nlos_sigma_m : float
        Map-aided pseudorange weighting (:class:`filters.models.shadow.MappedPseudorange`),
        0 = off (the default: the preset has no reflections): the variance of a pseudorange
        grows by ``(1 − P_vis) · nlos_sigma_m²``, ``P_vis`` the probability that its satellite
        clears the walls at the filter's position. 15 m measured (docs/son.md).
    """

    enabled: bool = True
    sigma_edge_deg: float = 0.5
    outlier_prob: float = 0.02
    apply_above: float = 0.3
    shrink_floor: float = 0.9
    min_gain: float = 0.9
    nlos_sigma_m: float = 0.0

    def __post_init__(self) -> None:
        if not isinstance(self.enabled, bool):
            raise ValueError(f"shadow.enabled: expected a bool, got {self.enabled!r}")
        _check_pos(self, ("sigma_edge_deg", "shrink_floor"))
        if not 0.0 <= self.outlier_prob < 0.5:
            raise ValueError(f"shadow.outlier_prob: must be in [0, 0.5), got {self.outlier_prob!r}")
        if not 0.0 <= self.apply_above < 1.0:
            raise ValueError(f"shadow.apply_above: must be in [0, 1), got {self.apply_above!r}")
        if self.shrink_floor >= 1.0:
            raise ValueError(f"shadow.shrink_floor: must be in (0, 1), got {self.shrink_floor!r}")
        if not self.shrink_floor <= self.min_gain < 1.0:
            raise ValueError(f"shadow.min_gain: must be in [shrink_floor, 1), got {self.min_gain!r}")
        _check_nonneg(self, ("nlos_sigma_m",))


@dataclass(frozen=True)
class SonInitConfig:
    """Initialisation choices.

    Attributes
    ----------
    mode : {"auto", "fix", "father", "aligned"}
        ``fix``: the first GNSS fix; ``father``: father broadcast + LOS + barometer at the first
        usable frame; ``auto``: the fix if there is one within ``fix_wait_s`` of the first IMU
        sample, else the father; ``aligned`` (simulation only): the son enters the canyon
        already aligned (as after a GNSS/INS phase in open sky) — the initial state is the
        truth at the first IMU sample plus an error drawn (``seed``) from the diagonal
        covariance ``aligned_sigma``, which is the filter's ``P0``.
    fix_wait_s : float
        s.
    seed : int
        Seed of the ``aligned`` initial error.
    aligned_sigma : dict
        1σ of the ``aligned`` start: ``pos_m``, ``vel_mps``, ``tilt_deg``, ``yaw_deg``,
        ``gyro_bias_dph`` (deg/h), ``accel_bias_mps2``.
    vel_sigma_mps : float
        1σ of the initial velocity per axis when it is not measured (father mode), m/s.
    min_los_elevation_deg : float
        Father mode: frames whose LOS rises less than this are skipped (the range from the
        height difference would be ill-conditioned), deg.
    ahrs : InitConfig
        Heading/tilt overrides (as for the chief).
    clock_drift_sigma : float
        1σ of the initial clock drift without Doppler, m/s (0.2 ppm: a TCXO at power-on).
    """

    mode: str = "auto"
    fix_wait_s: float = 1.0
    seed: int = 0
    aligned_sigma: dict = field(default_factory=lambda: {"pos_m": 2.0, "vel_mps": 0.1, "tilt_deg": 0.3,
                                                          "yaw_deg": 1.0, "gyro_bias_dph": 50.0,
                                                          "accel_bias_mps2": 0.01})
    vel_sigma_mps: float = 2.0
    min_los_elevation_deg: float = 15.0
    ahrs: InitConfig = field(default_factory=InitConfig)
    clock_drift_sigma: float = 60.0

    def __post_init__(self) -> None:
        if self.mode not in ("auto", "fix", "father", "aligned"):
            raise ValueError(f"init: expected 'auto', 'fix', 'father' or 'aligned', got {self.mode!r}")
        need = ("pos_m", "vel_mps", "tilt_deg", "yaw_deg", "gyro_bias_dph", "accel_bias_mps2")
        for k in need:
            v = self.aligned_sigma.get(k) if isinstance(self.aligned_sigma, dict) else None
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0.0):
                raise ValueError(f"aligned_sigma: {k!r} must be a number > 0, got {v!r}")
        _check_nonneg(self, ("fix_wait_s",))
        _check_pos(self, ("vel_sigma_mps", "clock_drift_sigma"))
        if not 0.0 <= self.min_los_elevation_deg < 90.0:
            raise ValueError(f"min_los_elevation_deg: must be in [0, 90), got {self.min_los_elevation_deg!r}")


@dataclass(frozen=True)
class SonConfig:
    """One run of the son filter.

    Attributes
    ----------
    name : str
        Configuration name (reporting; see :func:`parse_config`).
    use_los, use_baro, use_mag, use_fix : bool
        Sensor switches (``use_fix``: the receiver's fix replaces the pseudoranges at its epochs).
    pr : PrConfig
        ``pr.max_pr = 0``: no pseudoranges.
    los : FatherLosConfig
    baro : BaroConfig
    mag : MagConfig
        Magnetometer heading (6° disturbance, τ 60 s: the canyon's walls and the motors).
    mag_memory_s : float
        The filter's memory for the magnetometer disturbance, s (:func:`_memory_capped_mag`),
        when it is not a state.
    mag_bias_state : bool
        The magnetic heading disturbance is a Gauss–Markov state (σ ``mag.disturbance_sigma_deg``,
        τ ``mag.disturbance_tau_s``); the measurements then carry only the sensor noise. A
        memory-inflated white model trusts the long-term mean of a 6°, τ 60 s disturbance to
        ~1.5° over 5 min where its actual mean error is ~4°.
    init : SonInitConfig
    shadow : ShadowConfig
        Shadow matching against the city model (on when the flight has ``map.yaml`` and
        ``gnss0/sky.csv``).
    clock_h0, clock_h_minus2 : float
        Allan-variance coefficients of the receiver oscillator (typical TCXO).
    gate_prob : float
        χ² gate probability of every update.
    engine : {"filterpy", "joseph"}
    cov_dt : float
        Covariance step, s.
    max_lag : float
        How late a measurement may arrive and still be applied at its time, s (the LOS waits
        for the broadcast after the frame: up to ``max_interp_gap_s`` + the link latency).
    output_rate_hz : float
    converge_s : float
        Errors are counted from this long after the first IMU sample, s.
    recover_after : int
        Consecutive LOS rejections (none accepted) that trigger the covariance inflation;
        0 disables it (:func:`_run_filter`).
    recover_pos_sigma_m, recover_vel_sigma_mps, recover_yaw_sigma_deg : float
        1σ added to each position and velocity axis and to the heading then.
    vehicle, father : str or None
        Names; None → the flight's vehicles with role ``son`` and ``father``.
    """

    name: str = "ins+los+prall"
    use_los: bool = True
    use_baro: bool = True
    use_mag: bool = True
    use_fix: bool = False
    pr: PrConfig = field(default_factory=PrConfig)
    los: FatherLosConfig = field(default_factory=FatherLosConfig)
    baro: BaroConfig = field(default_factory=BaroConfig)
    mag: MagConfig = field(default_factory=lambda: MagConfig(disturbance_sigma_deg=6.0))
    mag_memory_s: float = 20.0
    mag_bias_state: bool = True
    init: SonInitConfig = field(default_factory=SonInitConfig)
    shadow: ShadowConfig = field(default_factory=ShadowConfig)
    clock_h0: float = 2.0e-19
    clock_h_minus2: float = 2.0e-20
    gate_prob: float = 0.999
    engine: str = "filterpy"
    cov_dt: float = 0.05
    max_lag: float = 7.0
    output_rate_hz: float = 10.0
    converge_s: float = 0.0
    recover_after: int = 5
    recover_pos_sigma_m: float = 20.0
    recover_vel_sigma_mps: float = 1.0
    recover_yaw_sigma_deg: float = 5.0
    vehicle: str | None = None
    father: str | None = None

    def __post_init__(self) -> None:
        if self.engine not in ("filterpy", "joseph"):
            raise ValueError(f"engine: expected 'filterpy' or 'joseph', got {self.engine!r}")
        if not 0.0 < self.gate_prob <= 1.0:
            raise ValueError(f"gate_prob: must be in (0, 1], got {self.gate_prob!r}")
        _check_pos(self, ("cov_dt", "output_rate_hz"))
        _check_nonneg(self, ("max_lag", "converge_s", "clock_h0", "clock_h_minus2", "mag_memory_s"))
        if isinstance(self.recover_after, bool) or not isinstance(self.recover_after, int) or self.recover_after < 0:
            raise ValueError(f"recover_after: must be an integer >= 0, got {self.recover_after!r}")
        _check_pos(self, ("recover_pos_sigma_m", "recover_vel_sigma_mps", "recover_yaw_sigma_deg"))
        for name in ("use_los", "use_baro", "use_mag", "use_fix"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"{name}: expected a bool, got {getattr(self, name)!r}")

    @property
    def full_sky(self) -> bool:
        """Whether the configuration runs on the full-sky twin of the flight (``gnss-ins``)."""
        return self.name == "gnss-ins"

    def replace_flat(self, **overrides) -> SonConfig:
        """This configuration with overrides named as in :meth:`from_name` (``pr_doppler`` …)."""
        top: dict = {}
        sub: dict[str, dict] = {"los": {}, "pr": {}, "baro": {}, "init": {}, "shadow": {}}
        for k, v in overrides.items():
            p = next((p for p in sub if k.startswith(p + "_")), None)
            if p is None:
                top[k] = v
            else:
                sub[p][k[len(p) + 1:]] = v
        for obj, kv, pre in [(self, top, "")] + [(getattr(self, p), kv, p + "_") for p, kv in sub.items()]:
            bad = sorted(set(kv) - {f.name for f in fields(obj)})
            if bad:
                raise ValueError(f"{', '.join(pre + b for b in bad)}: no such {type(obj).__name__} field")
        return replace(self, **top, **{p: replace(getattr(self, p), **kv) for p, kv in sub.items() if kv})

    @classmethod
    def from_name(cls, name: str, **overrides) -> SonConfig:
        """A configuration by name (:func:`parse_config`) with overrides.

        Overrides are :class:`SonConfig` fields, or fields of its parts prefixed ``los_``,
        ``pr_``, ``baro_``, ``init_``, ``shadow_`` (``los_source``, ``los_seed``, ``pr_memory_s``,
        ``shadow_enabled`` …).
        """
        sw = parse_config(name)
        kw = dict(overrides)
        parts = {"los": FatherLosConfig(), "pr": PrConfig(), "baro": BaroConfig(), "init": SonInitConfig(),
                 "shadow": ShadowConfig()}
        for p in parts:
            if p in kw:
                parts[p] = kw.pop(p)
        sub: dict[str, dict] = {p: {} for p in parts}
        for k in list(kw):
            for p in parts:
                if k.startswith(p + "_"):
                    sub[p][k[len(p) + 1:]] = kw.pop(k)
                    break
        sub["pr"].setdefault("max_pr", sw["max_pr"])
        if not sw["shadow"]:
            sub["shadow"].setdefault("enabled", False)
        if not sw["los"]:
            sub["los"]["source"] = "none"
        built = {p: replace(parts[p], **sub[p]) for p in parts}
        base = {"use_los": sw["los"], "use_baro": sw["baro"], "use_mag": sw["mag"]}
        base.update({k: kw.pop(k) for k in list(kw) if k in base})
        return cls(name=name, **base, **built, **kw)


# ------------------------------------------------------------------------ father broadcasts


@dataclass(frozen=True, eq=False)
class FatherBroadcasts:
    """The father's messages received by the son, by validity time.

    Attributes
    ----------
    t_valid : (K,) s
        Validity time of each payload (strictly increasing; a payload received twice is kept
        once, with its first arrival).
    t_arrival : (K,) s
        Receive time at the son.
    p_n : (K, 3)
        Father's visual centre in the flight's NED frame, m (antenna − lever arm, father
        assumed level).
    cov : (K, 3, 3)
        Its covariance, m² (broadcast covariance + the lever-arm residual).
    v_n : (K, 3)
        Broadcast velocity, m/s (NaN rows when absent).
    """

    t_valid: np.ndarray
    t_arrival: np.ndarray
    p_n: np.ndarray
    cov: np.ndarray
    v_n: np.ndarray


def read_father_broadcasts(flight, father: str, son: str, cfg: FatherLosConfig = FatherLosConfig()
                           ) -> FatherBroadcasts:
    """Read ``links/<father>__<son>.csv``.

    Parameters
    ----------
    flight : coopnav.io.Flight
    father, son : str
    cfg : FatherLosConfig
        ``father_tilt_sigma_deg`` for the lever-arm residual.

    Returns
    -------
    FatherBroadcasts

    Raises
    ------
    ValueError
        No such link in flight.yaml.
    """
    from coopnav.geodesy import geodetic_to_ned

    if not any(k.src == father and k.dst == son for k in flight.meta.links):
        raise ValueError(f"links: no links/{father}__{son}.csv in flight.yaml (the father's broadcast)")
    ln = flight.link(father, son)
    order = np.lexsort((ln["t_ns"], ln["valid_t_ns"]))  # by validity, then arrival
    vt = np.array(ln["valid_t_ns"][order], dtype=np.int64)
    keep = np.ones(vt.size, bool)
    keep[1:] = vt[1:] != vt[:-1]
    idx = order[keep]
    p = np.atleast_2d(geodetic_to_ned(ln["lat_deg"][idx], ln["lon_deg"][idx], ln["h"][idx], flight.meta.origin))
    c = [np.asarray(ln[k][idx], dtype=float) for k in ("cov_nn", "cov_ne", "cov_nd", "cov_ee", "cov_ed", "cov_dd")]
    cov = np.empty((idx.size, 3, 3))
    cov[:, 0, 0], cov[:, 0, 1], cov[:, 0, 2] = c[0], c[1], c[2]
    cov[:, 1, 0], cov[:, 1, 1], cov[:, 1, 2] = c[1], c[3], c[4]
    cov[:, 2, 0], cov[:, 2, 1], cov[:, 2, 2] = c[2], c[4], c[5]
    # the camera sees the father's body: remove its antenna lever arm (father assumed level)
    r = np.zeros(3)
    if "gnss0" in flight.vehicle(father).sensors:
        r = np.asarray(flight.sensor_yaml(father, "gnss0")["antenna_lever_arm_b"], dtype=float)
    tilt = math.radians(cfg.father_tilt_sigma_deg)
    rxy = float(np.hypot(r[0], r[1]))
    var_off = np.diag([rxy**2 / 2 + (r[2] * tilt) ** 2] * 2 + [(rxy * tilt) ** 2])
    p = p - np.array([0.0, 0.0, r[2]])
    v = np.column_stack([ln["v_n"][idx], ln["v_e"][idx], ln["v_d"][idx]]).astype(float)
    return FatherBroadcasts(t_valid=vt[keep] * 1e-9, t_arrival=np.asarray(ln["t_ns"][idx]) * 1e-9,
                            p_n=p, cov=cov + var_off, v_n=v)


def father_position_at(fb: FatherBroadcasts, t: float, cfg: FatherLosConfig = FatherLosConfig()):
    """Father's position at ``t`` from the broadcasts' *validity* times.

    Cubic Hermite interpolation (positions and velocities) between the two broadcasts that
    bracket ``t`` when their gap is ≤ ``max_interp_gap_s``; otherwise extrapolation with its
    velocity from the broadcast nearest in validity time, within ``max_extrap_s``.

    Parameters
    ----------
    fb : FatherBroadcasts
    t : float
        s.
    cfg : FatherLosConfig

    Returns
    -------
    (p_n (3,), R (3, 3), arrival s, mode) or None
        ``mode`` is ``"interp"`` or ``"extrap"``; ``arrival`` is when the last broadcast used
        reached the son. None when neither is possible.
    """
    tv = fb.t_valid
    if tv.size == 0:
        return None
    k = int(np.searchsorted(tv, t, side="right")) - 1
    sv2, sa2 = cfg.father_vel_sigma**2, cfg.father_accel_sigma**2
    if 0 <= k < tv.size - 1:
        h = tv[k + 1] - tv[k]
        if h <= cfg.max_interp_gap_s + 1e-9 and np.all(np.isfinite(fb.v_n[k])) and np.all(np.isfinite(fb.v_n[k + 1])):
            s = (t - tv[k]) / h
            h00, h10 = 2 * s**3 - 3 * s**2 + 1, s**3 - 2 * s**2 + s
            h01, h11 = -2 * s**3 + 3 * s**2, s**3 - s**2
            p = h00 * fb.p_n[k] + h10 * h * fb.v_n[k] + h01 * fb.p_n[k + 1] + h11 * h * fb.v_n[k + 1]
            # neighbouring broadcast errors are positively correlated: the weighted sum of the
            # covariances bounds the interpolated one; + the velocity terms and the cubic's
            # own error under a bounded acceleration (|e| ≤ a h²/16 at mid-interval)
            R = h00 * fb.cov[k] + h01 * fb.cov[k + 1]
            R = R + np.eye(3) * (((h10 * h) ** 2 + (h11 * h) ** 2) * sv2 + sa2 * (h * h / 16.0) ** 2)
            return p, R, float(max(fb.t_arrival[k], fb.t_arrival[k + 1])), "interp"
    cand = [j for j in (k, k + 1) if 0 <= j < tv.size]
    j = min(cand, key=lambda j: abs(t - tv[j]))
    dt = t - tv[j]
    if abs(dt) > cfg.max_extrap_s + 1e-9 or not np.all(np.isfinite(fb.v_n[j])):
        return None
    p = fb.p_n[j] + dt * fb.v_n[j]
    R = fb.cov[j] + np.eye(3) * (dt * dt * sv2 + sa2 * (0.5 * dt * dt) ** 2)
    return p, R, float(fb.t_arrival[j]), "extrap"


def father_iono_gain(flight, father: str, t: float, pr: PrConfig) -> np.ndarray | None:
    """Position error of the father's single-point fix per unit relative iono error, NED, m.

    ``g_f = [I₃ 0] (Aᵀ W A)⁻¹ Aᵀ W d`` at the father's epoch nearest to ``t``: rows
    ``A_i = [−u_i, 1]`` (``u_i`` the unit vector to satellite i in NED, from its elevation and
    azimuth), weights ``W = 1/σ_i²`` of the son's own pseudorange error model (white +
    multipath + near-constant, the father's receiver weighs its satellites the same way), and
    ``d_i`` the broadcast (Klobuchar) delay: a fix computed from ranges that are all too long by
    ``k·d_i`` is off by ``k·g_f``. Only the geometry of ``<father>/gnss0/raw.csv`` is used.

    Returns None without a father raw.csv or with fewer than 4 satellites at that epoch.
    """
    if "gnss0" not in flight.vehicle(father).sensors or not (flight.root / father / "gnss0" / "raw.csv").is_file():
        return None
    raw = flight.table(father, "gnss0/raw")
    t_ns = np.asarray(raw["t_ns"], dtype=np.int64)
    if t_ns.size == 0:
        return None
    te = t_ns[int(np.argmin(np.abs(t_ns * 1e-9 - t)))]
    rows = np.flatnonzero(t_ns == te)
    el = np.asarray(raw["elevation"], dtype=float)[rows]
    az = np.asarray(raw["azimuth"], dtype=float)[rows]
    iono = np.asarray(raw["iono_model"], dtype=float)[rows]
    tropo = np.asarray(raw["tropo_model"], dtype=float)[rows]
    ok = el >= math.radians(pr.min_elevation_deg)
    if int(np.sum(ok)) < 4:
        return None
    el, az, iono, tropo = el[ok], az[ok], iono[ok], tropo[ok]
    se = np.maximum(np.sin(el), 0.05)
    var = (0.3 / se) ** 2 + (pr.multipath_zenith_m / se) ** 2 + pr.sisre_m**2 + (pr.iono_frac * iono) ** 2 \
        + (pr.tropo_frac * tropo) ** 2
    u = np.column_stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), -np.sin(el)])
    A = np.column_stack([-u, np.ones(el.size)])
    W = 1.0 / var
    N = A.T @ (A * W[:, None])
    return np.linalg.solve(N, A.T @ (W * iono))[:3]


# ------------------------------------------------------------------------------ pseudoranges


@dataclass(frozen=True)
class PrBuild:
    """Pseudorange measurements and what happened to every epoch.

    Attributes
    ----------
    measurements : list of filters.measurements.Pseudorange
    available : int
        Pseudoranges in raw.csv (above the elevation cut-off).
    per_epoch : dict
        Histogram ``{number used in an epoch: epochs}``.
    replaced_by_fix : int
        Epochs whose pseudoranges gave way to the fix (``use_fix``).
    bias_sigma_m : dict
        ``sv_id → σ`` of the satellite's near-constant error (SISRE, iono and tropo residuals),
        its largest over the flight (rows used), m: the σ of its bias state.
    rates : list of filters.models.doppler.PseudorangeRate
        The Doppler of the same satellites (``cfg.doppler``).
    used_sv : dict
        ``epoch t_ns → satellite ids`` whose pseudoranges are used.
    nlos_sv : dict
        ``epoch t_ns → satellite ids`` tracked but taken for reflections by the C/N0 test
        (epochs with none are absent).
    cn0_test : str
        ``on``, ``off`` (``nlos_cn0_db`` = 0, or no pseudoranges asked for: ``max_pr`` 0; the
        fixes are tested all the same, :func:`_fixes_without_reflections`) or ``no C/N0
        profile`` (sensor.yaml lacks it).
    reflected : (N,) bool or None
        The C/N0 test's verdict on every row of raw.csv (None when nothing was built).
    """

    measurements: list
    available: int
    per_epoch: dict
    replaced_by_fix: int = 0
    bias_sigma_m: dict = field(default_factory=dict)
    rates: list = field(default_factory=list)
    used_sv: dict = field(default_factory=dict)
    nlos_sv: dict = field(default_factory=dict)
    cn0_test: str = "off"
    reflected: np.ndarray | None = None

    @property
    def nlos_excluded(self) -> int:
        """Tracked signals the C/N0 test took for reflections (above the elevation cut-off;
        the fixes are dropped for a reflection at any elevation, the receiver used it)."""
        return sum(len(v) for v in self.nlos_sv.values())


def _raw_table(flight, vehicle: str):
    if "gnss0" not in flight.vehicle(vehicle).sensors or not (flight.root / vehicle / "gnss0" / "raw.csv").is_file():
        raise ValueError(f"vehicle {vehicle!r}: no gnss0/raw.csv (pseudoranges)")
    return flight.table(vehicle, "gnss0/raw")


def _best_geometry(rows: list, k: int, el, az, sig, cfg: PrConfig) -> list:
    """The ``k`` rows whose weighted geometry gives the smallest position variance.

    Rows ``[u_i, 1]/σ_i`` (``u_i`` the unit vector to the satellite, in NED; 1 for the clock)
    with a weak prior (``select_prior_pos_m`` on each position axis, ``select_prior_clock_m``
    on the clock, the filter's typical knowledge): the criterion is the trace of the N, E, D
    block of ``(AᵀA + Λ)⁻¹`` (``select_axes="3d"``) or of its N, E block (``"horizontal"``).
    Exhaustive over the subsets (a canyon has a handful of satellites); ties keep the
    elevation order.
    """
    from itertools import combinations

    lam = np.diag([cfg.select_prior_pos_m**-2] * 3 + [cfg.select_prior_clock_m**-2])
    axes = slice(0, 3) if cfg.select_axes == "3d" else slice(0, 2)
    A = {i: np.array([math.cos(el[i]) * math.cos(az[i]), math.cos(el[i]) * math.sin(az[i]), -math.sin(el[i]), 1.0])
         / sig[i] for i in rows}
    best, best_v = None, math.inf
    for sub in combinations(rows, k):
        M = lam + sum(np.outer(A[i], A[i]) for i in sub)
        v = float(np.trace(np.linalg.inv(M)[axes, axes]))
        if v < best_v - 1e-12:
            best, best_v = list(sub), v
    return best


def build_pseudoranges(flight, vehicle: str, cfg: PrConfig, *, skip_epochs_ns=None,
                       bias_states: bool = False) -> PrBuild:
    """Pseudorange measurements of ``gnss0/raw.csv``, at most ``cfg.max_pr`` per epoch.

    Parameters
    ----------
    flight : coopnav.io.Flight
    vehicle : str
    cfg : PrConfig
    skip_epochs_ns : array_like of int64, optional
        Epochs whose pseudoranges are not used (replaced by the fix).
    bias_states : bool
        The filter carries each satellite's near-constant error as a state
        (``cfg.bias_states`` in :func:`run_son`): σ then holds only the noise and multipath;
        otherwise the near-constant errors are in σ, memory-inflated. The selection of K uses
        the full σ either way.

    Returns
    -------
    PrBuild
    """
    from filters.measurements import Pseudorange

    if cfg.max_pr == 0:
        return PrBuild([], 0, {})
    raw = _raw_table(flight, vehicle)
    y = flight.sensor_yaml(vehicle, "gnss0")
    lever = np.asarray(y["antenna_lever_arm_b"], dtype=float)
    s0 = cfg.sigma_white_m if cfg.sigma_white_m is not None else float(y["pseudorange_noise_std"])
    if not s0 > 0.0:
        raise ValueError(f"{vehicle}/gnss0/sensor.yaml: field 'pseudorange_noise_std': must be > 0, got {s0!r}")
    rate = float(y.get("raw_rate_hz", y["rate_hz"]))
    dt = 1.0 / rate
    k_mp = memory_inflation(dt, cfg.multipath_tau_s, cfg.memory_s) if cfg.multipath_tau_s > 0 else 1.0
    k_b = memory_inflation(dt, None, cfg.memory_s)
    t_ns = np.asarray(raw["t_ns"], dtype=np.int64)
    el = np.asarray(raw["elevation"], dtype=float)
    ok = el >= math.radians(cfg.min_elevation_deg)
    nlos, cn0_test = reflected_signals(raw, y, cfg, f"{vehicle}/gnss0/sensor.yaml")
    skip = set(int(t) for t in (skip_epochs_ns if skip_epochs_ns is not None else ()))
    se = np.maximum(np.sin(el), 0.05)
    var_fast = (s0 / se) ** 2 + k_mp * (cfg.multipath_zenith_m / se) ** 2
    var_bias = (cfg.sisre_m**2 + (cfg.iono_frac * raw["iono_model"]) ** 2
                + (cfg.tropo_frac * raw["tropo_model"]) ** 2)
    # σ of the per-satellite states: without the common atmosphere states, all of it
    var_sat = (cfg.sisre_m**2 + (cfg.iono_indep_frac * raw["iono_model"]) ** 2
               if cfg.common_atmosphere else var_bias)
    sig = np.sqrt(var_fast + k_b * var_bias)  # the selection's weights
    sig_meas = np.sqrt(var_fast) if bias_states else sig
    meas, hist, replaced = [], {}, 0
    used_sv: dict = {}
    bias_sigma: dict = {}
    rates = []
    if cfg.doppler:
        from filters.models.doppler import LAMBDA_L1, PseudorangeRate

        dop = np.asarray(raw["doppler"], dtype=float)
        sig_r = np.hypot(cfg.doppler_sigma_45_mps * 10.0 ** ((45.0 - np.asarray(raw["cn0"], dtype=float)) / 20.0),
                         cfg.doppler_floor_mps)
        # the broadcast satellite clock's rate, from its offsets at the satellite's epochs
        clk_rate = np.zeros(t_ns.size)
        sv_all = np.asarray(raw["sv_id"]).astype(str)
        for sv in np.unique(sv_all):
            ii = np.flatnonzero(sv_all == sv)
            if ii.size >= 2:
                clk_rate[ii] = np.gradient(np.asarray(raw["sat_clock"][ii], dtype=float), t_ns[ii] * 1e-9)
    bounds = np.flatnonzero(np.r_[True, t_ns[1:] != t_ns[:-1], True])
    nlos_sv: dict = {}
    for a, b in zip(bounds[:-1], bounds[1:]):
        rows = [i for i in range(a, b) if ok[i]]
        if int(t_ns[a]) in skip:
            replaced += 1
            continue
        if any(nlos[i] for i in rows):
            nlos_sv[int(t_ns[a])] = tuple(str(raw["sv_id"][i]) for i in rows if nlos[i])
            rows = [i for i in rows if not nlos[i]]
        # highest elevation first, ties by satellite id (deterministic)
        rows.sort(key=lambda i: (-el[i], str(raw["sv_id"][i])))
        if cfg.max_pr is not None and len(rows) > cfg.max_pr:
            if cfg.select == "elevation" or cfg.max_pr < 2:
                rows = rows[:cfg.max_pr]
            else:
                rows = _best_geometry(rows, cfg.max_pr, el, raw["azimuth"], sig, cfg)
        hist[len(rows)] = hist.get(len(rows), 0) + 1
        used_sv[int(t_ns[a])] = tuple(str(raw["sv_id"][i]) for i in rows)
        for i in rows:
            sv = str(raw["sv_id"][i])
            bias_sigma[sv] = max(bias_sigma.get(sv, 0.0), math.sqrt(float(var_sat[i])))
            meas.append(Pseudorange(
                t=float(t_ns[i] * 1e-9), sv_id=str(raw["sv_id"][i]), rho_m=float(raw["pseudorange"][i]),
                sat_p_e=(float(raw["sat_x"][i]), float(raw["sat_y"][i]), float(raw["sat_z"][i])),
                sat_clock_m=float(raw["sat_clock"][i]), iono_m=float(raw["iono_model"][i]),
                tropo_m=float(raw["tropo_model"][i]), sigma_m=float(sig_meas[i]), lever_arm_b=lever))
            if cfg.doppler and math.isfinite(dop[i]):
                rates.append(PseudorangeRate(
                    t=float(t_ns[i] * 1e-9), sv_id=sv, rate_mps=float(-LAMBDA_L1 * dop[i]),
                    sat_p_e=(float(raw["sat_x"][i]), float(raw["sat_y"][i]), float(raw["sat_z"][i])),
                    sat_v_e=(float(raw["sat_vx"][i]), float(raw["sat_vy"][i]), float(raw["sat_vz"][i])),
                    sat_clock_rate_mps=float(clk_rate[i]), sigma_mps=float(sig_r[i]), lever_arm_b=lever))
    return PrBuild(meas, int(np.sum(ok)), dict(sorted(hist.items())), replaced, dict(sorted(bias_sigma.items())),
                   rates, used_sv, nlos_sv, cn0_test, nlos)


def reflected_signals(raw: dict, sensor: dict, cfg: PrConfig, where: str) -> tuple[np.ndarray, str]:
    """The C/N0 test of :class:`PrConfig` (``nlos_cn0_db``) on every row of a raw.csv table.

    Parameters
    ----------
    raw : dict of arrays
        ``gnss0/raw`` table (``cn0``, ``elevation``).
    sensor : dict
        Its ``sensor.yaml`` (``cn0_zenith_dbhz``, ``cn0_horizon_dbhz``).
    cfg : PrConfig
    where : str
        The sensor.yaml's name, for the error message.

    Returns
    -------
    (flags (N,) bool, status str)
        ``flags[i]``: row i is taken for a reflection; status as ``PrBuild.cn0_test``.

    Raises
    ------
    ValueError
        Half a profile, or one whose horizon value exceeds its zenith value (naming the file
        and field).
    """
    from filters.models.pseudorange import open_sky_cn0

    n = len(raw["t_ns"])
    if not cfg.nlos_cn0_db > 0.0:
        return np.zeros(n, bool), "off"
    given = [k for k in ("cn0_zenith_dbhz", "cn0_horizon_dbhz") if k in sensor]
    if not given:
        return np.zeros(n, bool), "no C/N0 profile"
    if len(given) == 1:  # half a profile is a mistake in the file, not a receiver without one
        other = "cn0_horizon_dbhz" if given[0] == "cn0_zenith_dbhz" else "cn0_zenith_dbhz"
        raise ValueError(f"{where}: field {other!r}: missing ({given[0]} is given; the C/N0 test needs both)")
    cz, ch = float(sensor["cn0_zenith_dbhz"]), float(sensor["cn0_horizon_dbhz"])
    if ch > cz:
        raise ValueError(f"{where}: field 'cn0_horizon_dbhz': {ch} exceeds cn0_zenith_dbhz {cz}")
    deficit = open_sky_cn0(np.asarray(raw["elevation"], dtype=float), cz, ch) - np.asarray(raw["cn0"], dtype=float)
    return deficit > cfg.nlos_cn0_db, "on"


# ------------------------------------------------------------------------- shadow matching


@dataclass(frozen=True)
class ShadowBuild:
    """Shadow-matching epochs (:func:`build_shadow`).

    Attributes
    ----------
    measurements : list of filters.models.shadow.StreetShadow
    status : str
        ``used``, ``off`` (switched off), ``no map`` or ``no sky`` (the flight lacks the file).
    """

    measurements: list
    status: str
    street: dict | None = None


def build_shadow(flight, vehicle: str, cfg: ShadowConfig, prb: PrBuild) -> ShadowBuild:
    """One :class:`filters.models.shadow.StreetShadow` per epoch of ``gnss0/sky.csv``.

    Tracked = the satellites :func:`build_pseudoranges` used at the epoch; not tracked = the
    sky's ``tracked == 0`` rows and the signals its C/N0 test took for reflections
    (``PrConfig.nlos_cn0_db``); a tracked satellite left out by ``max_pr`` is not used (see
    :class:`ShadowConfig`).

    Parameters
    ----------
    flight : coopnav.io.Flight
    vehicle : str
    cfg : ShadowConfig
    prb : PrBuild
        The pseudoranges of the same run (``used_sv``).

    Returns
    -------
    ShadowBuild

    Raises
    ------
    ValueError
        ``map.yaml`` with more than one street (naming the file and the field).
    """
    from filters.models.shadow import StreetShadow

    city = flight.city_map()
    if city is None:
        return ShadowBuild([], "no map")
    if "gnss0" not in flight.vehicle(vehicle).sensors or not (flight.root / vehicle / "gnss0" / "sky.csv").is_file():
        return ShadowBuild([], "no sky")
    streets = city["streets"]
    if len(streets) != 1:
        raise ValueError(f"map.yaml: field 'streets': shadow matching supports one street, got {len(streets)}")
    st = streets[0]
    sky = flight.table(vehicle, "gnss0/sky")
    lever = tuple(float(x) for x in flight.sensor_yaml(vehicle, "gnss0")["antenna_lever_arm_b"])
    t_ns = np.asarray(sky["t_ns"], dtype=np.int64)
    sv = np.asarray(sky["sv_id"]).astype(str)
    el = np.asarray(sky["elevation"], dtype=float)
    az = np.asarray(sky["azimuth"], dtype=float)
    trk = np.asarray(sky["tracked"], dtype=int) == 1
    common = dict(axis_azimuth=math.radians(float(st["axis_azimuth_deg"])), center_ne=tuple(st["center_ne"]),
                  half_width_m=0.5 * float(st["width_m"]),
                  wall_top_d_m=float(st["ground_d_m"]) - float(st["wall_height_m"]),
                  sigma_wall_m=float(st["sigma_wall_m"]), sigma_height_m=float(st["sigma_height_m"]),
                  sigma_edge_deg=cfg.sigma_edge_deg, outlier_prob=cfg.outlier_prob, apply_above=cfg.apply_above,
                  shrink_floor=cfg.shrink_floor, min_gain=cfg.min_gain, lever_arm_b=lever)
    out = []
    bounds = np.flatnonzero(np.r_[True, t_ns[1:] != t_ns[:-1], True])
    for a, b in zip(bounds[:-1], bounds[1:]):
        used = set(prb.used_sv.get(int(t_ns[a]), ()))
        # a signal the C/N0 test took for a reflection: its satellite is hidden
        hidden = set(prb.nlos_sv.get(int(t_ns[a]), ()))
        rows = [i for i in range(a, b)
                if 0.0 < el[i] < 0.5 * math.pi - 1e-9 and (sv[i] in used or sv[i] in hidden or not trk[i])]
        if not rows:
            continue
        out.append(StreetShadow(t=float(t_ns[a] * 1e-9), elevation=el[rows], azimuth=az[rows],
                                visible=np.array([sv[i] in used for i in rows], dtype=bool), **common))
    return ShadowBuild(out, "used", common)


def map_aided_pseudoranges(flight, vehicle: str, meas: list, sb: ShadowBuild, sigma_nlos_m: float) -> list:
    """``meas`` with each :class:`filters.measurements.Pseudorange` wrapped in a
    :class:`filters.models.shadow.MappedPseudorange` (its noise grows with the probability that
    the street hides its satellite at the filter's position); the rest unchanged."""
    from filters.measurements import Pseudorange
    from filters.models.shadow import MappedPseudorange, StreetShadow

    if sb.street is None or not sigma_nlos_m > 0.0:
        return meas
    raw = flight.table(vehicle, "gnss0/raw")
    geo = {(int(t), str(v)): (float(e), float(a))
           for t, v, e, a in zip(raw["t_ns"], raw["sv_id"], raw["elevation"], raw["azimuth"])}
    out = []
    for m in meas:
        if isinstance(m, Pseudorange):
            el, az = geo[(int(round(m.t * 1e9)), m.sv_id)]
            if 0.0 < el < 0.5 * math.pi - 1e-9:
                st = StreetShadow(t=m.t, elevation=np.array([el]), azimuth=np.array([az]),
                                  visible=np.array([True]), **sb.street)
                m = MappedPseudorange(m, st, sigma_nlos_m)
        out.append(m)
    return out


# -------------------------------------------------------------------------------- father LOS


@dataclass(frozen=True)
class LosBuild:
    """Son→father LOS measurements and what happened to every frame.

    Attributes
    ----------
    measurements : list of filters.measurements.LosToFather
    arrival : ndarray (K,)
        When each can reach the filter, s (the frame, and the broadcasts it needs).
    frames : dict
        ``observed`` (LOS made), ``interp`` / ``extrap`` (how the father was placed),
        ``no_father`` (no broadcast near enough in validity time).
    """

    measurements: list
    arrival: np.ndarray
    frames: dict


def build_father_los(flight, son: str, father: str, imu, cfg: FatherLosConfig, *, tracks=None,
                     broadcasts: FatherBroadcasts | None = None, bias_state: bool = False) -> LosBuild:
    """Every son→father LOS measurement of the flight.

    Parameters
    ----------
    flight : coopnav.io.Flight
    son, father : str
    imu : coopnav.estimation.common.ImuData
        The son's gyro gives the rotation rate for the timing term.
    cfg : FatherLosConfig
    tracks : dict, optional
        Parsed ``track.csv`` (vision source; read when not given).
    broadcasts : FatherBroadcasts, optional
        Read when not given.
    bias_state : bool
        The filter carries the slow part of the father's broadcast error as states
        (``cfg.bias_state`` in :func:`run_son`): ``R_father`` is then only the fast part,
        ``fast_fraction²·fast_inflation`` × the broadcast covariance, not memory-inflated;
        otherwise the whole broadcast covariance, memory-inflated.

    Returns
    -------
    LosBuild
    """
    from coopnav.estimation.chief import los_observations, vision_tracks
    from filters.measurements import LosToFather, tangent_basis

    if cfg.source == "none":
        return LosBuild([], np.zeros(0), {})
    v_son = flight.vehicle(son)
    if "cam0" not in v_son.sensors:
        raise ValueError(f"vehicle {son!r}: no cam0, no LOS")
    if father not in v_son.targets:
        raise ValueError(f"vehicle {son!r}: {father!r} is not among its camera targets {list(v_son.targets)}")
    if cfg.source == "vision" and tracks is None:
        tracks = vision_tracks(flight.root)
    fb = broadcasts if broadcasts is not None else read_father_broadcasts(flight, father, son, cfg)
    camera = flight.camera(son)
    cam_yaml = flight.sensor_yaml(son, "cam0")
    T = np.asarray(cam_yaml["T_BS"], dtype=float)
    C_bc, r_cam_b = T[:3, :3], T[:3, 3]
    t_off = float(cam_yaml.get("time_offset_s", 0.0))
    rate = float(cam_yaml["rate_hz"])
    k_mount = memory_inflation(1.0 / rate, None, cfg.memory_s)
    R_mount = math.radians(cfg.mount_sigma_deg) ** 2 * k_mount * np.eye(2)
    k_f = memory_inflation(1.0 / rate, cfg.father_tau_s, cfg.memory_s)
    if bias_state:
        k_f = 1.0
        fb = replace(fb, cov=fb.cov * (cfg.fast_fraction**2 * cfg.fast_inflation))
    rng = np.random.default_rng(cfg.seed)
    t_ns, _uv, los, cov3 = los_observations(flight, son, father, cfg, camera, rng, tracks)
    meas, arrival = [], []
    frames = {"observed": 0, "interp": 0, "extrap": 0, "no_father": 0}
    for f in range(t_ns.size):
        t_f = float(t_ns[f] * 1e-9 + t_off)
        fp = father_position_at(fb, t_f, cfg)
        if fp is None:
            frames["no_father"] += 1
            continue
        p_f, R_f, arr, mode = fp
        u = los[f]
        B = tangent_basis(u)
        R2 = B.T @ cov3[f] @ B + R_mount
        if cfg.time_sigma_s > 0.0:
            w_c = C_bc.T @ imu.gyro_at(t_f)
            g = B.T @ np.cross(u, w_c)
            R2 = R2 + cfg.time_sigma_s**2 * np.outer(g, g)
        meas.append(LosToFather(t=t_f, los_c=u, R_los=R2, p_father_n=p_f, R_father=k_f * R_f, C_bc=C_bc,
                                source=father, lever_arm_b=r_cam_b))
        arrival.append(max(float(t_ns[f] * 1e-9), arr))
        frames["observed"] += 1
        frames[mode] += 1
    return LosBuild(meas, np.array(arrival, dtype=float), frames)


# ------------------------------------------------------------------------------------ baro


def baro_bias_model(flight, vehicle: str, cfg: BaroConfig) -> tuple[float, float | None]:
    """σ (m) and correlation time (s, None = constant) of the barometer's bias: the
    configuration's, else ``altitude_bias_sigma`` / ``altitude_bias_tau_s`` of ``baro0/sensor.yaml``
    (3 m, constant when absent)."""
    y = flight.sensor_yaml(vehicle, "baro0")
    sb = cfg.bias_sigma_m if cfg.bias_sigma_m is not None else float(y.get("altitude_bias_sigma", 3.0))
    tau = cfg.bias_tau_s if cfg.bias_tau_s is not None else y.get("altitude_bias_tau_s")
    return float(sb), (None if tau is None or float(tau) <= 0.0 else float(tau))


def build_baro(flight, vehicle: str, cfg: BaroConfig, *, bias_state: bool = False) -> list:
    """Barometric altitude measurements, one per ``1/rate_hz`` window (mean of its samples).

    The datum is the origin's ellipsoidal height: the baro's offset from it (geoid, weather)
    is part of the bias σ.

    Parameters
    ----------
    flight : coopnav.io.Flight
    vehicle : str
    cfg : BaroConfig
    bias_state : bool
        The filter carries the bias as a state (``cfg.bias_state`` in :func:`run_son`): σ is
        then the white noise only.

    Returns
    -------
    list of filters.measurements.BaroAltitude
    """
    from filters.measurements import BaroAltitude

    if "baro0" not in flight.vehicle(vehicle).sensors:
        raise ValueError(f"vehicle {vehicle!r}: no baro0")
    y = flight.sensor_yaml(vehicle, "baro0")
    sw = cfg.sigma_white_m if cfg.sigma_white_m is not None else float(y["altitude_noise_std"])
    sb = cfg.bias_sigma_m if cfg.bias_sigma_m is not None else float(y.get("altitude_bias_sigma", 3.0))
    tau = cfg.bias_tau_s if cfg.bias_tau_s is not None else y.get("altitude_bias_tau_s")
    tab = flight.table(vehicle, "baro0")
    t = np.asarray(tab["t_ns"], dtype=np.int64) * 1e-9
    h = np.asarray(tab["altitude"], dtype=float)
    if t.size == 0:
        return []
    w = 1.0 / cfg.rate_hz
    k = memory_inflation(w, None if tau is None else float(tau), cfg.memory_s)
    win = np.floor((t - t[0]) / w + 1e-9).astype(np.int64)
    bounds = np.flatnonzero(np.r_[True, win[1:] != win[:-1], True])
    offset = float(flight.meta.origin.h_m)
    out = []
    for a, b in zip(bounds[:-1], bounds[1:]):
        n = b - a
        sig = math.sqrt(sw * sw / n + (0.0 if bias_state else k * sb * sb))
        if not sig > 0.0:
            raise ValueError(f"{vehicle}/baro0/sensor.yaml: altitude noise and bias are both 0")
        out.append(BaroAltitude(t=float(t[a:b].mean()), h=float(h[a:b].mean()), sigma=sig, offset=offset))
    return out


# -------------------------------------------------------------------------------- initialisation


def _fixes_without_reflections(flight, son: str, fixes, cfg: PrConfig):
    """The receiver's fixes without those of epochs where the C/N0 test takes a tracked signal
    for a reflection (the fix is made of it: metres of excess path in a solution whose
    reported σ knows nothing of them, and a start from it stays over-confident).

    A fix belongs to the raw epoch nearest to it within half a raw period (``raw_rate_hz``):
    a converted log stamps the two from different messages, not always to the nanosecond.

    Returns ``(fixes or None, number dropped)``; unchanged when the test is off, or impossible
    (no raw.csv, no C/N0 profile).
    """
    if fixes is None or fixes.t_ns.size == 0 or not cfg.nlos_cn0_db > 0.0:
        return fixes, 0
    if not (flight.root / son / "gnss0" / "raw.csv").is_file():
        return fixes, 0
    raw = _raw_table(flight, son)
    y = flight.sensor_yaml(son, "gnss0")
    flags, status = reflected_signals(raw, y, cfg, f"{son}/gnss0/sensor.yaml")
    if status != "on" or not flags.any():
        return fixes, 0
    bad = np.unique(np.asarray(raw["t_ns"], dtype=np.int64)[flags])
    tol_ns = 0.5e9 / float(y.get("raw_rate_hz", y["rate_hz"]))
    i = np.searchsorted(bad, fixes.t_ns)  # the flagged epochs just before and at-or-after each fix
    before, after = bad[np.maximum(i - 1, 0)], bad[np.minimum(i, bad.size - 1)]
    keep = np.minimum(np.abs(fixes.t_ns - before), np.abs(after - fixes.t_ns)) >= tol_ns
    if keep.all():
        return fixes, 0
    return fixes.subset(keep), int(np.sum(~keep))


def _clock_from_raw(flight, son: str, p_ant_n: np.ndarray, t0: float, v_n: np.ndarray, ecef, reflected=None):
    """Clock bias (at ``t0``) and drift from the first raw epoch at or after ``t0``.

    ``reflected`` (raw.csv rows, bool): signals taken for reflections, left out (a reflection's
    metres of excess path would move the median). Returns ``(bias, drift, n_sat)`` or None when
    raw.csv has no epoch after ``t0``.
    """
    from filters.models.pseudorange import C_LIGHT, OMEGA_IE

    try:
        raw = _raw_table(flight, son)
    except ValueError:
        return None
    t = np.asarray(raw["t_ns"], dtype=np.int64) * 1e-9
    direct = np.ones(t.size, bool) if reflected is None else ~np.asarray(reflected, bool)
    later = np.flatnonzero((t >= t0 - 1e-9) & direct)
    if later.size == 0:
        return None
    te = t[later[0]]
    rows = later[np.abs(t[later] - te) < 1e-9]
    p_rx = ecef.p_e0 + ecef.C_en @ p_ant_n
    v_rx = ecef.C_en @ v_n
    lam = C_LIGHT / 1575.42e6
    bias, drift = [], []
    for i in rows:
        s = np.array([raw["sat_x"][i], raw["sat_y"][i], raw["sat_z"][i]])
        d = s - p_rx
        r = float(np.linalg.norm(d))
        sag = OMEGA_IE / C_LIGHT * (s[0] * p_rx[1] - s[1] * p_rx[0])
        bias.append(raw["pseudorange"][i] - r - sag + raw["sat_clock"][i]
                    - raw["iono_model"][i] - raw["tropo_model"][i])
        dop = raw["doppler"][i]
        if np.isfinite(dop):
            vs = np.array([raw["sat_vx"][i], raw["sat_vy"][i], raw["sat_vz"][i]])
            drift.append(-lam * dop - (d / r) @ (vs - v_rx))
    b = float(np.median(bias))
    dr = float(np.median(drift)) if drift else math.nan
    if math.isfinite(dr):
        b -= dr * (te - t0)
    return b, dr, int(rows.size)


def initial_son_state(flight, son: str, imu, ahrs, baro: list, los: LosBuild, cfg: SonInitConfig, layout, ecef,
                      *, fixes=None, father_bias_cov=None, baro_bias_var: float | None = None,
                      reflected_rows=None):
    """Initial nominal state and covariance of the son (see the module docstring).

    Parameters
    ----------
    flight : coopnav.io.Flight
    son : str
    imu : ImuData
    ahrs : tuple or None
        :func:`coopnav.estimation.common.ahrs_attitude` output.
    baro : list of BaroAltitude
        For the father mode (built with the filter's noise, or any).
    los : LosBuild
        LOS measurements with the father's position (father mode).
    cfg : SonInitConfig
    layout : filters.errorstate.StateLayout
        With the clock.
    ecef : filters.models.pseudorange.EcefOrigin
    fixes : GnssFixes, optional
        Read as they are when not given (:func:`son_inputs` passes them without those of
        epochs with a reflection, :func:`_fixes_without_reflections`).
    father_bias_cov : ndarray (3, 3), optional
        Covariance of the slow part of the father's broadcast error when it is a state
        (block ``father_bias``; the LOS measurements' ``R_father`` then holds only the fast
        part): father mode adds it to the father's uncertainty and sets the son position ↔
        bias cross-covariance (the son starts where the biased father puts it).
    baro_bias_var : float, optional
        Variance of the barometer bias when it is a state (block ``baro_bias``), m²: the same
        for the height.
    reflected_rows : (N,) bool, optional
        raw.csv rows the C/N0 test took for reflections (``PrBuild.reflected``): the clock
        start leaves them out.

    Returns
    -------
    state0 : NavState
    P0 : ndarray (n, n)
        In ``layout`` order; the Gauss–Markov blocks are zero except the father-mode
        cross-covariances above (the caller fills their diagonal blocks).
    t0 : float
        s.
    info : dict
        ``mode`` (``fix``/``father``) and the clock source.

    Raises
    ------
    ValueError
        No fix (fix mode), no usable frame (father mode), or neither (auto).
    """
    from coopnav.estimation import common as cm
    from filters import so3
    from filters.ins import NavState

    if fixes is None:
        fixes = cm.load_gnss_fixes(flight, son)
    mode = cfg.mode
    if mode == "auto":
        first = fixes.t[fixes.t >= imu.t[0] - 1e-9]
        mode = "fix" if first.size and first[0] <= imu.t[0] + cfg.fix_wait_s + 1e-9 else "father"
    kb, kd = layout.index("clock_bias"), layout.index("clock_drift")
    info: dict = {"mode": mode}
    if mode == "fix":
        from filters.errorstate import StateLayout

        # the navigation + clock states from the fix; Gauss–Markov blocks (after them) stay 0
        base = StateLayout(layout.extras)
        state0, P_nav, t0 = cm.initial_state(imu, fixes, ahrs, cfg.ahrs, base,
                                             extra_sigma={"clock_bias": 1.0, "clock_drift": 1.0})
        P0 = np.zeros((layout.dim, layout.dim))
        P0[:base.dim, :base.dim] = P_nav
        p_ant = state0.p_n + state0.C_nb @ fixes.lever_arm_b
        sig_p = float(np.linalg.norm(np.sqrt(np.diag(P0)[layout.p])))
    elif mode == "father":
        if ahrs is None:
            raise ValueError(f"vehicle {son!r}: the father initialisation needs the AHRS attitude (no ahrs0)")
        if not los.measurements:
            raise ValueError(
                f"initialisation: no LOS to the father with a broadcast position (and no fix); LOS frames "
                f"{dict(los.frames)} (with --los vision: see the reasons in results/track.csv)")
        if not baro:
            raise ValueError(f"vehicle {son!r}: the father initialisation needs the barometer (no baro0)")
        t_a, C_a, sig_tilt, sig_yaw = ahrs
        a = cfg.ahrs
        sig_tilt = math.radians(a.tilt_sigma_deg) if a.tilt_sigma_deg is not None else max(sig_tilt, math.radians(0.5))
        sig_yaw = math.radians(a.yaw_sigma_deg) if a.yaw_sigma_deg is not None else max(sig_yaw, math.radians(10.0))
        t_b = np.array([b.t for b in baro])
        from filters.measurements import tangent_basis

        chosen = None
        for m in sorted(los.measurements, key=lambda m: m.t):
            if m.t < imu.t[0]:
                continue
            j = int(np.clip(np.searchsorted(t_a, m.t), 0, t_a.size - 1))
            C0 = C_a[j]
            if a.yaw_deg is not None:
                r_, p_, _ = so3.dcm_to_euler(C0)
                C0 = so3.euler_to_dcm(r_, p_, math.radians(a.yaw_deg))
            d_n = C0 @ m.C_bc @ m.los_c
            if -d_n[2] < math.sin(math.radians(cfg.min_los_elevation_deg)):
                continue
            jb = int(np.argmin(np.abs(t_b - m.t)))
            if abs(t_b[jb] - m.t) > 1.0:
                continue
            chosen = (m, C0, baro[jb])
            break
        if chosen is None:
            raise ValueError("initialisation: no frame with a father position, an upward LOS and a barometer sample")
        m, C0, b = chosen
        B = tangent_basis(m.los_c)

        def solve(x):
            # x = [δp_father (3), δh_baro, δθ (3), δlos (2)]
            C = so3.exp(x[4:7]) @ C0
            u = m.los_c + B @ x[7:9]
            u = u / np.linalg.norm(u)
            d = C @ m.C_bc @ u
            pf = m.p_father_n + x[0:3]
            p_d = b.offset - (b.h + x[3])  # body down from the baro
            rc = C @ m.lever_arm_b
            rng_ = (pf[2] - (p_d + rc[2])) / d[2]
            p_cam = pf - rng_ * d
            return np.array([p_cam[0] - rc[0], p_cam[1] - rc[1], p_d])

        x0 = np.zeros(9)
        p0 = solve(x0)
        J = np.zeros((3, 9))
        for i in range(9):
            e = np.zeros(9)
            e[i] = 1e-6 if i >= 3 else 1e-3
            J[:, i] = (solve(x0 + e) - solve(x0 - e)) / (2 * e[i])
        Sx = np.zeros((9, 9))
        Sx[0:3, 0:3] = m.R_father + (0.0 if father_bias_cov is None else father_bias_cov)
        Sx[3, 3] = b.sigma**2 + (0.0 if baro_bias_var is None else baro_bias_var)
        Sx[4:7, 4:7] = np.diag([sig_tilt**2, sig_tilt**2, sig_yaw**2])
        Sx[7:9, 7:9] = m.R_los
        t0 = float(m.t)
        state0 = NavState.from_dcm(p_n=p0, v_n=np.zeros(3), C_nb=C0)
        P0 = np.zeros((layout.dim, layout.dim))
        P0[layout.p, layout.p] = J @ Sx @ J.T
        P0[layout.p, layout.att] = J @ Sx[:, 4:7]
        P0[layout.att, layout.p] = P0[layout.p, layout.att].T
        P0[layout.att, layout.att] = Sx[4:7, 4:7]
        P0[layout.v, layout.v] = cfg.vel_sigma_mps**2 * np.eye(3)
        P0[layout.bg, layout.bg] = imu.gyro_bias_sigma**2 * np.eye(3)
        P0[layout.ba, layout.ba] = imu.accel_bias_sigma**2 * np.eye(3)
        # the broadcast is p_father + b_f and the baro reads −p_d + b: x[0:3] = −b_f, x[3] = −b
        if father_bias_cov is not None and layout.has_block("father_bias"):
            fb = layout.block("father_bias")
            P0[layout.p, fb] = -J[:, 0:3] @ father_bias_cov
            P0[fb, layout.p] = P0[layout.p, fb].T
            P0[fb, fb] = father_bias_cov
        if baro_bias_var is not None and layout.has_block("baro_bias"):
            kb_ = layout.block("baro_bias")
            P0[layout.p, kb_] = -J[:, 3:4] * baro_bias_var
            P0[kb_, layout.p] = P0[layout.p, kb_].T
            P0[kb_, kb_] = baro_bias_var
        # a tiny floor keeps the Cholesky check happy where J is rank-deficient (none expected)
        P0 = 0.5 * (P0 + P0.T) + 1e-12 * np.eye(layout.dim)
        lever = np.zeros(3)
        if "gnss0" in flight.vehicle(son).sensors:
            lever = np.asarray(flight.sensor_yaml(son, "gnss0")["antenna_lever_arm_b"], dtype=float)
        p_ant = p0 + C0 @ lever
        sig_p = float(np.sqrt(np.trace(P0[layout.p, layout.p])))
        info.update(frame_t=t0, p0=p0.tolist())
    elif mode == "aligned":
        truth = cm.load_truth(flight, son)
        if truth is None:
            raise ValueError("init aligned: needs the ground truth (a simulated flight)")
        from filters.errorstate import inject

        a = cfg.aligned_sigma
        t0 = float(max(imu.t[0], truth.t[0]))
        tr = truth.at(np.array([round(t0 * 1e9)], dtype=np.int64))
        true = NavState(p_n=tr["p_n"][0], v_n=tr["v_n"][0], q_nb=tr["q_nb"][0], b_g=tr["b_g"][0], b_a=tr["b_a"][0])
        sig = np.zeros(layout.dim)
        sig[layout.p] = a["pos_m"]
        sig[layout.v] = a["vel_mps"]
        sig[layout.att] = np.radians([a["tilt_deg"], a["tilt_deg"], a["yaw_deg"]])
        sig[layout.bg] = math.radians(a["gyro_bias_dph"]) / 3600.0
        sig[layout.ba] = a["accel_bias_mps2"]
        sig[kb] = sig[kd] = 1.0  # replaced below
        rng = np.random.default_rng(cfg.seed)
        err = sig * rng.standard_normal(layout.dim)
        err[kb] = err[kd] = 0.0
        state0 = inject(true, -err, layout)  # est = true ⊖ err, to first order
        P0 = np.diag(sig**2)
        lever = np.zeros(3)
        if "gnss0" in flight.vehicle(son).sensors:
            lever = np.asarray(flight.sensor_yaml(son, "gnss0")["antenna_lever_arm_b"], dtype=float)
        p_ant = state0.p_n + state0.C_nb @ lever
        sig_p = float(np.sqrt(3.0) * a["pos_m"])
    else:
        raise ValueError(f"init: unknown mode {mode!r}")
    # the receiver clock
    sig_v = float(np.sqrt(np.max(np.diag(P0)[layout.v])))
    clk = _clock_from_raw(flight, son, p_ant, t0, state0.v_n, ecef, reflected_rows)
    if clk is None:
        bias, drift, sb, sd = 0.0, 0.0, 3.0e5, cfg.clock_drift_sigma
        info["clock"] = "none"
    else:
        bias, drift, _n = clk
        if math.isfinite(drift):
            sd = sig_v + 0.5
            info["clock"] = "raw+doppler"
        else:
            drift, sd = 0.0, cfg.clock_drift_sigma
            info["clock"] = "raw"
        # the position error projects onto the satellite directions, the drift over the gap
        sb = math.hypot(sig_p + 5.0, sd * 1.0)
    state0 = state0.replace(clock_bias_m=bias, clock_drift_mps=drift)
    P0 = P0.copy()
    P0[kb, :] = P0[:, kb] = 0.0
    P0[kd, :] = P0[:, kd] = 0.0
    P0[kb, kb], P0[kd, kd] = sb**2, sd**2
    return state0, P0, t0, info


# -------------------------------------------------------------------------------- the run


@dataclass(frozen=True, eq=False)
class SonRun:
    """Result of :func:`run_son`.

    Attributes
    ----------
    t_ns : ndarray (M,) int64
    estimates : filters.errorstate.Estimates
    layout : filters.errorstate.StateLayout
    summary : dict
        Figures of merit (JSON-ready).
    series : dict or None
        ``t`` (s), ``e_pos`` (M, 3) truth − estimate, ``sigma_pos`` (M, 3), ``nees_pos`` (M,)
        — None without ground truth.
    counts : dict
    nis_log : list of filters.errorstate.NisRecord
    """

    t_ns: np.ndarray
    estimates: object
    layout: object
    summary: dict
    series: dict | None
    counts: dict
    nis_log: list


def _memory_capped_mag(mag: MagConfig, memory_s: float) -> MagConfig:
    """The magnetometer configuration whose correlation inflation equals :func:`memory_inflation`.

    :func:`coopnav.estimation.common.mag_headings` inflates the disturbance variance by
    :func:`~coopnav.estimation.common.correlation_inflation` of its τ; for the son the factor is
    capped at the filter's memory like every other correlated error, which is the same as
    using the τ' with ``(1 + ρ')/(1 − ρ') = k``, ``ρ' = (k − 1)/(k + 1)``.
    """
    dt = 1.0 / mag.rate_hz
    tau = mag.disturbance_tau_s if mag.disturbance_tau_s > 0.0 else None
    if tau is None:
        return mag
    k = memory_inflation(dt, tau, memory_s)
    if k <= 1.0:
        return replace(mag, disturbance_tau_s=0.0)
    rho = (k - 1.0) / (k + 1.0)
    return replace(mag, disturbance_tau_s=-dt / math.log(rho))


def _role(flight, role: str, name: str | None) -> str:
    if name is not None:
        flight.vehicle(name)
        return name
    found = [v.name for v in flight.meta.vehicles if v.role == role]
    if len(found) != 1:
        raise ValueError(f"flight.yaml: expected exactly one vehicle with role {role!r}, found {found}; name it")
    return found[0]


def _position_metrics(t_ns, est, truth, layout, t_start: float) -> tuple[dict, dict | None]:
    from filters.consistency import chi2_bounds, nees

    keys = ("pos_rmse_m", "horiz_rmse_m", "vert_rmse_m", "pos_max_m", "nees_mean", "nees_in_95_pct", "vel_rmse_mps",
            "heading_rmse_deg", "nees_att_mean", "final_pos_err_m")
    nan = float("nan")
    if truth is None:
        return {**dict.fromkeys(keys, nan), "n_epochs": 0}, None
    from filters import so3

    tr = truth.at(t_ns)
    e = tr["p_n"] - est.p_n
    P = est.P[:, layout.p, layout.p]
    nees_p = nees(e, P)
    dth = so3.log(np.einsum("nij,nkj->nik", so3.quat_to_dcm(tr["q_nb"]), so3.quat_to_dcm(est.q_nb)))
    nees_a = nees(dth, est.P[:, layout.att, layout.att])
    t = np.asarray(t_ns) * 1e-9
    series = {"t": t, "e_pos": e, "sigma_pos": np.sqrt(np.diagonal(P, axis1=1, axis2=2)), "nees_pos": nees_p,
              "e_att": dth}
    m = t >= t_start - 1e-9
    if not np.any(m):
        return {**dict.fromkeys(keys, nan), "n_epochs": 0}, series
    lo, hi = chi2_bounds(3, 1, 0.95)
    d3 = np.sum(e[m] ** 2, axis=1)
    yaw_e = (so3.dcm_to_euler(so3.quat_to_dcm(est.q_nb[m]))[:, 2]
             - so3.dcm_to_euler(so3.quat_to_dcm(tr["q_nb"][m]))[:, 2])
    yaw_e = (yaw_e + math.pi) % (2 * math.pi) - math.pi
    return {
        "pos_rmse_m": float(np.sqrt(np.mean(d3))),
        "horiz_rmse_m": float(np.sqrt(np.mean(np.sum(e[m, :2] ** 2, axis=1)))),
        "vert_rmse_m": float(np.sqrt(np.mean(e[m, 2] ** 2))),
        "pos_max_m": float(np.sqrt(np.max(d3))),
        "nees_mean": float(np.mean(nees_p[m])),
        "nees_in_95_pct": 100.0 * float(np.mean((nees_p[m] >= lo) & (nees_p[m] <= hi))),
        "vel_rmse_mps": float(np.sqrt(np.mean(np.sum((tr["v_n"][m] - est.v_n[m]) ** 2, axis=1)))),
        "heading_rmse_deg": float(np.degrees(np.sqrt(np.mean(yaw_e**2)))),
        "nees_att_mean": float(np.mean(nees_a[m])),
        "final_pos_err_m": float(np.sqrt(d3[-1])),
        "n_epochs": int(np.sum(m)),
    }, series


def _position_from_los(m, C_nb: np.ndarray, p_d: float, min_rise: float = 0.2):
    """The son's position on the measured LOS to the father at the height ``p_d`` (down, m).

    ``p_cam = p_father − r d_n`` with ``d_n = C_nb C_bc u_c`` and ``r`` from the height
    difference; None when the LOS rises less than ``min_rise`` (sine of the elevation).
    """
    d = C_nb @ m.C_bc @ m.los_c
    if -d[2] < min_rise:
        return None
    rc = C_nb @ m.lever_arm_b
    r = (m.p_father_n[2] - (p_d + rc[2])) / d[2]
    if not r > 0.0:
        return None
    return m.p_father_n - r * d - rc


def _run_filter(ekf, new_filter, t_out, meas, arrival, t_last: float, config: SonConfig, layout):
    """Feed the measurements in arrival order, report at ``t_out``, recover from a lost lock.

    As :meth:`filters.errorstate.ErrorStateEKF.run` (every measurement that has arrived by an
    output time has been applied), plus the recovery: ``recover_after`` LOS updates rejected in a
    row with none accepted in between mean that the prediction has drifted beyond what its
    covariance admits (typically after the father left the field of view for a while and the
    son coasted on a few pseudoranges): the position is moved onto the last measured LOS at the
    filter's height and attitude (the father re-anchors the son), the position, velocity and
    heading covariances are inflated (``recover_*``) and the filter restarts from there
    (recorded in ``recoveries``).

    Returns
    -------
    est : Estimates
    ekf : ErrorStateEKF
        The last filter.
    book : dict
        ``counts``, ``nis_log``, ``late_replayed``, ``too_late``, ``recoveries`` (times, s),
        merged over the restarts.
    """
    from filters.errorstate import Estimates
    from filters.measurements import LosToFather

    book = {"counts": {}, "nis_log": [], "late_replayed": 0, "too_late": {}, "recoveries": []}

    def merge(f):
        for k, v in f.counts.items():
            t = book["counts"].setdefault(k, {"used": 0, "rejected": 0})
            t["used"] += v["used"]
            t["rejected"] += v["rejected"]
        book["nis_log"] += f.nis_log
        book["late_replayed"] += f.late_replayed
        for k, c in f.too_late.items():
            book["too_late"][k] = book["too_late"].get(k, 0) + c

    order = np.argsort(arrival, kind="stable")
    M, n = t_out.size, layout.dim
    out = {k: np.empty((M, d)) for k, d in (("p_n", 3), ("v_n", 3), ("q_nb", 4), ("b_g", 3), ("b_a", 3),
                                             ("clock", 2))}
    Ps = np.empty((M, n, n))
    nb = n - layout.blocks_start
    xb = np.empty((M, nb)) if nb else None
    streak, j = 0, 0
    for k_out, to in enumerate(t_out):
        while j < order.size and arrival[order[j]] <= to:
            m = meas[order[j]]
            j += 1
            if m.t > t_last + 1e-9:
                book["too_late"]["beyond_imu"] = book["too_late"].get("beyond_imu", 0) + 1
                continue
            r = ekf.update(m)
            if not (isinstance(m, LosToFather) and r.dof):
                continue
            if r.accepted:
                streak = 0
                continue
            streak += 1
            if config.recover_after and streak >= config.recover_after:
                st, P = ekf.estimate_at(ekf.t)
                p_los = _position_from_los(m, st.C_nb, float(st.p_n[2]))
                if p_los is not None:  # re-anchor on the father along the measured LOS
                    st = st.replace(p_n=p_los + st.v_n * (ekf.t - m.t))
                P = P.copy()
                P[layout.p, layout.p] += config.recover_pos_sigma_m**2 * np.eye(3)
                P[layout.v, layout.v] += config.recover_vel_sigma_mps**2 * np.eye(3)
                P[layout.att.stop - 1, layout.att.stop - 1] += math.radians(config.recover_yaw_sigma_deg) ** 2
                merge(ekf)
                book["recoveries"].append(float(ekf.t))
                ekf = new_filter(st, P, ekf.t, ekf.blocks or None)
                streak = 0
        st, P = ekf.estimate_at(to)
        out["p_n"][k_out], out["v_n"][k_out], out["q_nb"][k_out] = st.p_n, st.v_n, st.q_nb
        out["b_g"][k_out], out["b_a"][k_out] = st.b_g, st.b_a
        out["clock"][k_out] = (st.clock_bias_m, st.clock_drift_mps)
        Ps[k_out] = P
        if xb is not None:
            xb[k_out] = np.concatenate(list(ekf.blocks.values()))
    merge(ekf)
    book["counts"] = dict(sorted(book["counts"].items()))
    return Estimates(t=np.asarray(t_out, dtype=float).copy(), P=Ps, blocks=xb, **out), ekf, book


@dataclass(frozen=True, eq=False)
class SonInputs:
    """Everything :func:`run_son` (and the factor graph, :func:`coopnav.estimation.graph.run_son`)
    feeds the filter: the flight's streams as measurements, the state layout with the
    Gauss–Markov blocks the configuration asks for, and the initial state.

    Attributes
    ----------
    flight : coopnav.io.Flight
    son, father : str
        Vehicle names (``father`` None when neither the LOS nor the father start needs it).
    imu : coopnav.estimation.common.ImuData
    fixes, ahrs, truth
        The son's GNSS fixes (without those of epochs with a reflection,
        :func:`_fixes_without_reflections`), AHRS attitude and ground truth (None when absent).
    env, ecef
        Earth model and ECEF origin of :func:`coopnav.estimation.common.environment`.
    meas : list
        Measurements from ``t0`` on (pseudoranges and their rates, baro, magnetometer, LOS, fixes).
    arrival : (len(meas),) s
        When each is available to the filter (the LOS: when the broadcast after it arrived).
    prb : PrBuild
    n_mag : int
        Magnetometer headings built.
    los : LosBuild
    broadcasts : FatherBroadcasts or None
    layout : filters.errorstate.StateLayout
    state0, P0, t0
        Initial nominal state, error covariance and time (s).
    init : dict
        How the filter started (:func:`initial_son_state`).
    load, build : coopnav.estimation.common.Stopwatch
        Time spent reading the flight and building the streams (``runtime_s`` counts ``build``).
    shadow : ShadowBuild
        The shadow-matching epochs (:func:`build_shadow`).
    fixes_reflected : int
        Fixes left out because the C/N0 test took a signal of their epoch for a reflection.
    """

    flight: object
    son: str
    father: str | None
    imu: object
    fixes: object
    ahrs: object
    truth: object
    env: object
    ecef: object
    meas: list
    arrival: np.ndarray
    prb: PrBuild
    n_mag: int
    los: LosBuild
    broadcasts: FatherBroadcasts | None
    layout: object
    state0: object
    P0: np.ndarray
    t0: float
    init: dict
    load: Stopwatch
    build: Stopwatch
    shadow: ShadowBuild = field(default_factory=lambda: ShadowBuild([], "off"))
    fixes_reflected: int = 0


def son_inputs(flight_dir, config: SonConfig, *, tracks=None) -> SonInputs:
    """Read a flight and build the son's measurement streams, state layout and initial state
    as ``config`` asks (see :class:`SonInputs`; the switches of :data:`NO_STATES` turn the
    Gauss–Markov blocks off).

    Parameters
    ----------
    flight_dir : path-like or coopnav.io.Flight
    config : SonConfig
    tracks : dict, optional
        Parsed ``track.csv`` for ``los.source == "vision"``.
    """
    from coopnav.estimation import common as cm
    from coopnav.io import Flight
    from filters.errorstate import GaussMarkovBlock, StateLayout
    from filters.models.baro import BARO_BIAS
    from filters.models.los import FATHER_BIAS
    from filters.models.mag import MAG_BIAS
    from filters.models.pseudorange import IONO_SCALE, TROPO_SCALE, pr_bias_block

    with Stopwatch() as sw_load:
        flight = flight_dir if isinstance(flight_dir, Flight) else Flight.open(flight_dir)
        son = _role(flight, "son", config.vehicle)
        imu = cm.load_imu(flight, son)
        fixes = cm.load_gnss_fixes(flight, son) if "gnss0" in flight.vehicle(son).sensors else None
        fixes, fixes_reflected = _fixes_without_reflections(flight, son, fixes, config.pr)
        ahrs = cm.ahrs_attitude(flight, son)
        truth = cm.load_truth(flight, son)
        env, ecef = cm.environment(flight)
        need_father = config.use_los or config.init.mode != "fix"
        father = _role(flight, "father", config.father) if need_father else None
        if config.use_los and config.los.source == "vision" and tracks is None:
            from coopnav.estimation.chief import vision_tracks

            tracks = vision_tracks(flight.root)
    with Stopwatch() as sw_build:
        meas: list = []
        arrival: list = []
        fix_epochs = np.zeros(0, dtype=np.int64)
        if config.use_fix and fixes is not None:
            fx = cm.gnss_measurements(fixes)
            meas += fx
            arrival += [m.t for m in fx]
            fix_epochs = fixes.t_ns
        prb = build_pseudoranges(flight, son, config.pr, skip_epochs_ns=fix_epochs, bias_states=config.pr.bias_states)
        meas += prb.measurements + prb.rates
        arrival += [m.t for m in prb.measurements + prb.rates]
        has_baro = "baro0" in flight.vehicle(son).sensors
        baro_state = config.use_baro and config.baro.bias_state and has_baro
        baro = build_baro(flight, son, config.baro, bias_state=baro_state) if has_baro else []
        if config.use_baro:
            if not baro:
                raise ValueError(f"vehicle {son!r}: use_baro needs a baro0")
            meas += baro
            arrival += [m.t for m in baro]
        n_mag = 0
        mag_state = config.use_mag and config.mag_bias_state and "mag0" in flight.vehicle(son).sensors
        if config.use_mag and "mag0" in flight.vehicle(son).sensors:
            mag_cfg = (replace(config.mag, disturbance_sigma_deg=0.0) if mag_state
                       else _memory_capped_mag(config.mag, config.mag_memory_s))
            mags = cm.mag_headings(flight, son, mag_cfg, ahrs=ahrs)
            meas += mags
            arrival += [m.t for m in mags]
            n_mag = len(mags)
        # the LOS is built even when unused: the father initialisation needs it
        los_cfg = config.los if config.use_los else replace(config.los, source="truth")
        father_state = config.use_los and config.los.bias_state
        fbc = None
        if father is not None and (config.use_los or config.init.mode != "fix"):
            if not config.use_los and los_cfg.source == "truth" and "cam0" not in flight.vehicle(son).sensors:
                los = LosBuild([], np.zeros(0), {})
            else:
                fbc = read_father_broadcasts(flight, father, son, los_cfg)
                los = build_father_los(flight, son, father, imu, los_cfg, tracks=tracks, broadcasts=fbc,
                                       bias_state=father_state)
        else:
            los = LosBuild([], np.zeros(0), {})
        shadow = (build_shadow(flight, son, config.shadow, prb)
                  if config.shadow.enabled and not config.full_sky else ShadowBuild([], "off"))
        meas = map_aided_pseudoranges(flight, son, meas, shadow, config.shadow.nlos_sigma_m)
        meas += shadow.measurements
        arrival += [m.t for m in shadow.measurements]
        if config.use_los:
            meas += los.measurements
            arr = np.concatenate([np.asarray(arrival, dtype=float), los.arrival])
        else:
            arr = np.asarray(arrival, dtype=float)
        # near-constant errors as Gauss–Markov states (docs/son.md, "Correlated errors")
        blocks, P_blocks = [], {}
        father_cov0 = None
        if father_state and fbc is not None and fbc.t_valid.size:
            sig_f = config.los.bias_sigma_scale * np.sqrt(np.median(np.diagonal(fbc.cov, axis1=1, axis2=2), axis=0))
            blocks.append(GaussMarkovBlock(FATHER_BIAS, 3, tuple(sig_f), config.los.bias_tau_s, unit="m"))
            father_cov0 = fbc.cov  # the one nearest to t0 is picked below
        baro_var0 = None
        if baro_state:
            sb, tau_b = baro_bias_model(flight, son, config.baro)
            blocks.append(GaussMarkovBlock(BARO_BIAS, 1, sb, tau_b, unit="m"))
            baro_var0 = sb * sb
        if mag_state:
            sm = math.radians(config.mag.disturbance_sigma_deg)
            tau_m = config.mag.disturbance_tau_s if config.mag.disturbance_tau_s > 0.0 else None
            blocks.append(GaussMarkovBlock(MAG_BIAS, 1, sm, tau_m, unit="rad"))
            P_blocks[MAG_BIAS] = sm * sm
        if config.pr.bias_states and prb.measurements:
            if config.pr.common_atmosphere:
                for name, sg in ((IONO_SCALE, config.pr.iono_frac), (TROPO_SCALE, config.pr.tropo_frac)):
                    blocks.append(GaussMarkovBlock(name, 1, sg, config.pr.bias_tau_s))
                    P_blocks[name] = sg * sg
            for sv, sg in prb.bias_sigma_m.items():
                blocks.append(GaussMarkovBlock(pr_bias_block(sv), 1, sg, config.pr.bias_tau_s, unit="m"))
                P_blocks[pr_bias_block(sv)] = sg * sg
        layout = StateLayout.with_clock(blocks)
        if father_cov0 is not None:
            # the first LOS's father covariance at the start: the broadcast nearest to the first frame
            t_first = los.measurements[0].t if los.measurements else float(imu.t[0])
            j = int(np.argmin(np.abs(fbc.t_valid - t_first)))
            father_cov0 = config.los.bias_sigma_scale**2 * fbc.cov[j]
        state0, P0, t0, init_info = initial_son_state(flight, son, imu, ahrs, baro, los, config.init, layout, ecef,
                                                      fixes=fixes, father_bias_cov=father_cov0,
                                                      baro_bias_var=baro_var0, reflected_rows=prb.reflected)
        for name, var in ((FATHER_BIAS, father_cov0), (BARO_BIAS, baro_var0), *P_blocks.items()):
            if var is not None and layout.has_block(name):
                sl = layout.block(name)
                # not already set with its cross-covariances (the father start leaves a 1e-12 floor)
                if np.max(np.abs(P0[sl, sl])) < 1e-9:
                    P0[sl, sl] = P0[sl, sl] + var
        init_info["father_iono_gain_m"] = None
        if config.los.iono_coupling and layout.has_block(FATHER_BIAS) and layout.has_block(IONO_SCALE):
            g_f = father_iono_gain(flight, father, t0, config.pr)
            if g_f is not None:
                fb_, ki = layout.block(FATHER_BIAS), layout.block(IONO_SCALE)
                c = g_f * float(P0[ki, ki][0, 0])  # cov(b_f, k) = g_f σ_k²
                # keep P0 positive definite: b_f's own σ must cover its iono part
                need = np.outer(g_f, g_f) * float(P0[ki, ki][0, 0])
                Pf = P0[fb_, fb_]
                lam = np.linalg.eigvalsh(Pf - need).min()
                if lam < 0.05 * np.linalg.eigvalsh(Pf).min():
                    P0[fb_, fb_] = Pf + need
                P0[fb_, ki] = c[:, None]
                P0[ki, fb_] = c[None, :]
                # the son's position from the father start inherits it: cov(p, k) = cov(p, b_f) ...
                # through the start's Jacobian: δp = −J_f b_f  →  cov(p, k) = −J_f g_f σ_k²
                cpf = P0[layout.p, fb_]
                if np.any(cpf):
                    Jf = -cpf @ np.linalg.inv(father_cov0)
                    P0[layout.p, ki] = (-Jf @ c)[:, None]
                    P0[ki, layout.p] = P0[layout.p, ki].T
                try:
                    np.linalg.cholesky(P0)
                except np.linalg.LinAlgError:
                    raise ValueError("initialisation: the father/son iono coupling made P0 indefinite") from None
                init_info["father_iono_gain_m"] = g_f.tolist()
        # measurements before the initial time cannot be applied
        keep = np.array([m.t >= t0 - 1e-9 for m in meas], dtype=bool)
        meas = [m for m, k in zip(meas, keep) if k]
        arr = arr[keep] if arr.size else arr
    return SonInputs(flight, son, father, imu, fixes, ahrs, truth, env, ecef, meas, arr, prb, n_mag, los, fbc,
                     layout, state0, P0, t0, init_info, sw_load, sw_build, shadow, fixes_reflected)


def run_son(flight_dir, config: SonConfig = SonConfig(), *, tracks=None) -> SonRun:
    """Run the son filter over a flight.

    Parameters
    ----------
    flight_dir : path-like or coopnav.io.Flight
        For ``gnss-ins`` (``config.full_sky``) this must already be the full-sky flight
        (:func:`full_sky_flight`); :func:`estimate` and :func:`compare` take care of it.
    config : SonConfig
    tracks : dict, optional
        Parsed ``track.csv`` for ``los.source == "vision"``.

    Returns
    -------
    SonRun
    """
    from coopnav.estimation import common as cm
    from filters.errorstate import ClockNoise, ErrorStateEKF
    from filters.measurements import GnssPosition, GnssVelocity

    d = son_inputs(flight_dir, config, tracks=tracks)
    imu, env, ecef, layout, meas, arr = d.imu, d.env, d.ecef, d.layout, d.meas, d.arrival
    state0, P0, t0, truth, prb, los, n_mag, init_info = d.state0, d.P0, d.t0, d.truth, d.prb, d.los, d.n_mag, d.init
    with Stopwatch() as sw_run:
        t_out_ns = cm.output_times(imu, t0, config.output_rate_hz)
        clock_noise = ClockNoise.from_allan(config.clock_h0, config.clock_h_minus2)

        def new_filter(state, P, t, blocks0=None):
            f = ErrorStateEKF(state, P, t, env, imu.noise, layout=layout, clock_noise=clock_noise, ecef=ecef,
                              gate_prob=config.gate_prob, cov_dt=config.cov_dt, max_lag=config.max_lag,
                              engine=config.engine, blocks0=blocks0)
            i0 = max(0, int(np.searchsorted(imu.t, t, side="right")) - 1)
            f.add_imu_block(imu.t[i0:], imu.w_b[i0:], imu.f_b[i0:])
            return f

        ekf = new_filter(state0, P0, t0)
        est, ekf, book = _run_filter(ekf, new_filter, t_out_ns * 1e-9, meas, arr, float(imu.t[-1]), config, layout)
    t_start = float(imu.t[0]) + config.converge_s
    metrics, series = _position_metrics(t_out_ns, est, truth, layout, t_start)
    counts = book["counts"]
    t_out = t_out_ns * 1e-9
    duration = float(t_out[-1] - t_out[0]) if t_out.size else 0.0

    def c(kind, k):
        return int(counts.get(kind, {}).get(k, 0))

    n_pr_fix = sum(isinstance(m, GnssPosition | GnssVelocity) for m in meas)
    wall = d.build.wall + sw_run.wall  # building the streams + filtering (reading the files is load_s)
    summary = {
        **metrics,
        "los_used": c("los_father", "used"),
        "los_rejected": c("los_father", "rejected"),
        "pr_used": c("pr", "used"),
        "pr_rejected": c("pr", "rejected"),
        "pr_available": prb.available,
        "pr_per_epoch": {str(k): v for k, v in prb.per_epoch.items()},
        "pr_cn0_test": prb.cn0_test,
        "pr_nlos_excluded": prb.nlos_excluded,
        "baro_used": c("baro", "used"),
        "baro_rejected": c("baro", "rejected"),
        "mag_used": c("mag", "used"),
        "mag_available": n_mag,
        "fix_used": c("gnss_pos", "used"),
        "fix_measurements": n_pr_fix,
        "fix_reflected": d.fixes_reflected,
        "shadow": d.shadow.status,
        "shadow_epochs": len(d.shadow.measurements),
        "shadow_used": c("shadow", "used"),
        "los_frames": los.frames if config.use_los else {},
        "counts": counts,
        "late_replayed": book["late_replayed"],
        "too_late": book["too_late"],
        "recoveries": len(book["recoveries"]),
        "recovery_times_s": book["recoveries"],
        "init": init_info,
        "t0_s": t0,
        "converge_s": config.converge_s,
        "runtime_s": wall,
        "realtime_factor": duration / wall if wall > 0 else float("inf"),
        "cpu_s": d.build.cpu + sw_run.cpu,
        "load_s": d.load.wall,
        "duration_s": duration,
        "config": config.name,
        "los": config.los.source if config.use_los else "none",
        "max_pseudoranges": config.pr.max_pr,
        "engine": config.engine,
        "seed": config.los.seed,
    }
    return SonRun(t_out_ns, est, layout, summary, series, counts, book["nis_log"])


@dataclass(frozen=True, eq=False)
class MonteCarlo:
    """Result of :func:`monte_carlo`.

    Attributes
    ----------
    t : ndarray (M,)
        Common epochs, s from the flight start.
    nees : ndarray (N, M)
        Position NEES of every run (χ²(3) when consistent).
    err : ndarray (N, M, 3)
        Position errors (truth − estimate), m.
    sigma : ndarray (N, M, 3)
        Filter 1σ, m.
    report : filters.consistency.ConsistencyReport
        Average NEES per epoch with its 95 % band for N runs.
    summaries : list of dict
    seeds : list of int
    """

    t: np.ndarray
    nees: np.ndarray
    err: np.ndarray
    sigma: np.ndarray
    report: object
    summaries: list
    seeds: list


def monte_carlo(preset: str, seeds, workdir, config: SonConfig | None = None, *,
                duration_s: float | None = None, epoch_dt: float = 1.0, t_min: float = 0.0,
                overrides: dict | None = None, keep: bool = False) -> MonteCarlo:
    """Position NEES of the son filter over simulated flights, one per seed.

    Each seed simulates a geometry-only flight of ``preset`` (with ``overrides``, e.g. the link
    options or ``{"vehicles": {"son": {"gnss": {"nlos_prob": 0.3}}}}``,
    :func:`coopnav.sim.scenario.load_scenario`) into ``workdir`` (deleted after its run unless
    ``keep``), runs ``config`` with the LOS noise and the aligned-start seeds = the flight seed,
    and samples the position error and covariance every ``epoch_dt`` from ``t_min``.

    Returns
    -------
    MonteCarlo
    """
    import shutil

    from coopnav.sim.simulate import simulate_flight
    from filters.consistency import nees_report

    seeds = [int(s) for s in seeds]
    if not seeds:
        raise ValueError("seeds: at least one")
    config = config if config is not None else SonConfig.from_name("ins+los+pr2")
    if config.full_sky:
        raise ValueError("config: gnss-ins needs the full-sky twin; run it with run_son on full_sky_flight()")
    workdir = Path(workdir)
    errs, Ps, sums, t_ref = [], [], [], None
    for seed in seeds:
        out = workdir / f"{Path(str(preset)).stem}_s{seed}"
        simulate_flight(preset, out, seed=seed, duration_s=duration_s, images=False, progress=False, overwrite=True,
                        overrides=overrides)
        cfg = replace(config, los=replace(config.los, seed=seed), init=replace(config.init, seed=seed))
        run = run_son(out, cfg)
        if not keep:
            shutil.rmtree(out, ignore_errors=True)
        s = run.series
        grid = np.arange(max(t_min, float(s["t"][0])), float(s["t"][-1]) + 1e-9, epoch_dt)
        idx = np.clip(np.searchsorted(s["t"], grid - 1e-6), 0, s["t"].size - 1)
        t_here = s["t"][idx]
        if t_ref is None:
            t_ref = t_here
        n = min(t_ref.size, t_here.size)
        t_ref = t_ref[:n]
        errs = [a[:n] for a in errs] + [s["e_pos"][idx[:n]]]
        Ps = [a[:n] for a in Ps] + [run.estimates.P[idx[:n]][:, run.layout.p, run.layout.p]]
        sums.append(run.summary)
    E, P = np.stack(errs), np.stack(Ps)
    report = nees_report(E, P)
    from filters.consistency import nees

    return MonteCarlo(t=t_ref, nees=nees(E, P), err=E, sigma=np.sqrt(np.diagonal(P, axis1=-2, axis2=-1)),
                      report=report, summaries=sums, seeds=seeds)


# ------------------------------------------------------------------------ full-sky twin


def full_sky_flight(flight, out, *, elevation_mask_deg: float | None = None) -> Path:
    """Re-simulate a simulated flight with the son's sky unobstructed (the ``gnss-ins`` reference).

    The flight's scenario (the document ``flight.yaml`` records in ``truth.scenario_doc``; for
    flights simulated before it was recorded, the file ``truth.scenario_file``, else the preset
    named ``scenario``) is copied with the son's ``gnss.mask`` switched to ``elevation`` (everything else — multipath,
    the receiver, the seed, the duration, the link options — unchanged) to a temporary file and
    simulated geometry-only into ``out``. Every random stream of the simulator is spawned from
    the seed per stage, so the trajectory and the IMU are the same; this is checked (the son's
    IMU samples must be identical) and a mismatch — e.g. a scenario file edited since — is an
    error.

    Parameters
    ----------
    flight : coopnav.io.Flight
    out : path-like
        Folder of the full-sky flight (overwritten).
    elevation_mask_deg : float, optional
        Elevation mask of the full-sky receiver (default: the scenario's, 10°).

    Returns
    -------
    Path

    Raises
    ------
    ValueError
        A real flight (no seed), an unknown scenario, or a twin that does not reproduce the IMU.
    """
    import tempfile

    import yaml

    from coopnav.sim.scenario import resolve_scenario
    from coopnav.sim.simulate import simulate_flight

    meta = flight.meta
    if meta.seed is None:
        raise ValueError("gnss-ins: the full-sky reference needs a simulated flight (flight.yaml seed is null)")
    son = _role(flight, "son", None)
    truth = meta.truth if hasattr(meta.truth, "get") else {}
    recorded = truth.get("scenario_doc")
    if recorded:
        from coopnav.io.flight import thaw

        doc = thaw(recorded)
        path = Path(str(truth.get("scenario_file") or f"{meta.scenario}.yaml"))
        where = f"flight.yaml truth.scenario_doc ({path.name})"
    else:
        src = truth.get("scenario_file")
        try:
            path = resolve_scenario(src if src and Path(str(src)).is_file() else meta.scenario)
        except ValueError:
            path = resolve_scenario(Path(str(src)).stem if src else meta.scenario)
        doc = yaml.safe_load(Path(path).read_text())
        where = str(path)
    found = False
    for v in doc.get("vehicles", []):
        if v.get("name") == son:
            g = dict(v.get("gnss") or {})
            g["mask"] = "elevation"
            if elevation_mask_deg is not None:
                g["elevation_mask_deg"] = float(elevation_mask_deg)
            v["gnss"] = g
            found = True
    if not found:
        raise ValueError(f"gnss-ins: vehicle {son!r} is not in the scenario {where}")
    link = dict(meta.truth.get("link", {})) if hasattr(meta.truth, "get") else {}
    out = Path(out)
    with tempfile.TemporaryDirectory(prefix="coopnav-fullsky-") as tmp:
        sc = Path(tmp) / Path(path).name
        sc.write_text(yaml.safe_dump(doc, sort_keys=False))
        simulate_flight(sc, out, seed=int(meta.seed), duration_s=float(meta.duration_s), images=False,
                        progress=False, overwrite=True, overrides={"link": link} if link else None)
    from coopnav.io import Flight

    twin = Flight.open(out)
    a, b = flight.table(son, "imu0"), twin.table(son, "imu0")
    same = a["t_ns"].shape == b["t_ns"].shape and all(np.array_equal(a[k], b[k]) for k in a)
    if not same:
        raise ValueError(f"gnss-ins: the full-sky re-simulation of {flight.root} does not reproduce its IMU "
                         f"(scenario {where} changed since the flight was simulated?)")
    return out


# ------------------------------------------------------------------------------ CLI glue


def config_from_options(name: str, opts: dict, flight) -> SonConfig:
    """The :class:`SonConfig` of a named configuration and the CLI options (``estimate``,
    ``compare``, ``run``, the graph case and the benchmarks share it).

    Parameters
    ----------
    name : str
        A key of :data:`CONFIGS`.
    opts : dict
        CLI options: ``los`` (None/"auto": vision for a flight with images, else truth),
        ``seed`` (default: the flight's), ``pixel_sigma``, ``engine``, ``gate_prob``,
        ``output_rate``, ``converge_s``, ``no_baro``, ``no_mag``, ``use_fix``, ``init``,
        ``no_shadow``, ``nlos_sigma``, ``nlos_cn0``.
    flight : coopnav.io.Flight

    Returns
    -------
    SonConfig
    """
    los_source = opts.get("los")
    if los_source in (None, "auto"):
        los_source = "vision" if flight.meta.images else "truth"
    sw = parse_config(name)
    overrides: dict = {}
    if sw["los"]:
        overrides["los_source"] = los_source
    seed = opts.get("seed")
    if seed is None:
        seed = flight.meta.seed if flight.meta.seed is not None else 0
    overrides["los_seed"] = int(seed)
    overrides["init_seed"] = int(seed)
    if opts.get("pixel_sigma") is not None:
        overrides["los_pixel_sigma_px"] = float(opts["pixel_sigma"])
    for opt, key in (("engine", "engine"), ("gate_prob", "gate_prob"), ("output_rate", "output_rate_hz"),
                     ("converge_s", "converge_s")):
        if opts.get(opt) is not None:
            overrides[key] = opts[opt]
    if opts.get("no_baro"):
        overrides["use_baro"] = False
    if opts.get("no_mag"):
        overrides["use_mag"] = False
    if opts.get("use_fix"):
        overrides["use_fix"] = True
    if opts.get("no_shadow"):
        overrides["shadow_enabled"] = False
    if opts.get("nlos_sigma") is not None:
        overrides["shadow_nlos_sigma_m"] = float(opts["nlos_sigma"])
    if opts.get("nlos_cn0") is not None:
        overrides["pr_nlos_cn0_db"] = float(opts["nlos_cn0"])
    if opts.get("init") is not None:
        overrides["init_mode"] = opts["init"]
    return SonConfig.from_name(name, **overrides)


def _estimate_config_name(opts: dict) -> str:
    name = opts.get("config")
    k = opts.get("max_pseudoranges")
    if k is not None and (isinstance(k, bool) or int(k) != k or k < 0):
        raise ValueError(f"--max-pseudoranges: must be an integer >= 0, got {k!r}")
    if name is not None:
        sw = parse_config(name)
        if k is not None and sw["max_pr"] != k:
            raise ValueError(f"--max-pseudoranges {k} contradicts --config {name}")
        if opts.get("no_los") and sw["los"]:
            raise ValueError(f"--no-los contradicts --config {name}")
        return name
    kk = "all" if k is None else str(int(k))
    return f"ins+pr{kk}" if opts.get("no_los") else f"ins+los+pr{kk}"


def _run_named(flight, name: str, opts: dict, tracks=None, twin_dir=None) -> SonRun:
    cfg = config_from_options(name, opts, flight)
    if not cfg.full_sky:
        return run_son(flight, cfg, tracks=tracks)
    import shutil
    import tempfile

    from coopnav.io import Flight

    tmp = tempfile.mkdtemp(prefix="coopnav-son-fullsky-") if twin_dir is None else None
    try:
        out = Path(tmp if tmp else twin_dir) / "full_sky"
        if not (out / "flight.yaml").is_file():
            full_sky_flight(flight, out)
        return run_son(Flight.open(out), cfg)
    finally:
        if tmp:
            shutil.rmtree(tmp, ignore_errors=True)


def estimate(flight_dir, method: str = "ekf", **opts) -> dict:
    """``coopnav estimate FLIGHT --case son``: one configuration, writes ``results/son_<method>.csv``.

    Parameters
    ----------
    flight_dir : path-like
    method : str
        One of :data:`METHODS`.
    **opts
        CLI options: ``config`` (a name of :func:`parse_config`), ``max_pseudoranges`` (K, default
        all), ``no_los``, ``los``, ``seed``, ``pixel_sigma``, ``no_baro``, ``no_mag``, ``use_fix``,
        ``no_shadow``, ``init``, ``engine``, ``gate_prob``, ``output_rate``, ``converge_s``, ``out``.

    Returns
    -------
    dict
        The summary (:data:`SUMMARY_KEYS` and more).
    """
    from coopnav.estimation.common import write_results_csv
    from coopnav.io import Flight

    if method in EXTERNAL_METHODS:
        return _external(method).estimate(flight_dir, "son", method, **opts)
    if method not in METHODS:
        raise ValueError(f"--method: case 'son' has methods {list(METHODS) + list(EXTERNAL_METHODS)}, got {method!r}")
    flight_dir = Path(flight_dir)
    flight = Flight.open(flight_dir)
    name = _estimate_config_name(opts)
    run = _run_named(flight, name, opts)
    out = opts.get("out")
    path = write_results_csv(out if out is not None else flight_dir / "results" / f"son_{method}.csv",
                             run.t_ns, run.estimates, run.layout)
    return {"case": "son", "method": method, **run.summary, "results_csv": str(path)}


def compare(flight_dir, methods=None, configs=None, **opts) -> list[dict]:
    """``coopnav compare FLIGHT --case son``: one row per (method, config).

    Each row has the summary keys plus ``method`` and ``config``; each run also writes
    ``results/son_<method>_<config>.csv`` (``+`` kept in the name). ``gnss-ins`` runs on the
    full-sky twin of the flight (:func:`full_sky_flight`, simulated once into a temporary
    folder).
    """
    import shutil
    import tempfile

    from coopnav.estimation.common import write_results_csv
    from coopnav.io import Flight

    flight_dir = Path(flight_dir)
    flight = Flight.open(flight_dir)
    methods = list(methods or METHODS)
    configs = list(configs or CONFIGS)
    for m in methods:
        if m not in METHODS and m not in EXTERNAL_METHODS:
            raise ValueError(f"--methods: case 'son' has methods {list(METHODS) + list(EXTERNAL_METHODS)}, got {m!r}")
    for c in configs:
        parse_config(c)
    tracks = None
    vision = opts.get("los") == "vision" or (opts.get("los") is None and flight.meta.images)
    if vision and any(parse_config(c)["los"] for c in configs):
        from coopnav.estimation.chief import vision_tracks

        tracks = vision_tracks(flight_dir)
    rows = []
    tmp = tempfile.mkdtemp(prefix="coopnav-son-")
    try:
        for method in methods:
            if method in EXTERNAL_METHODS:
                rows += _external(method).compare(flight_dir, "son", methods=[method], configs=configs, **opts)
                continue
            for name in configs:
                run = _run_named(flight, name, opts, tracks=tracks, twin_dir=tmp)
                path = write_results_csv(flight_dir / "results" / f"son_{method}_{name}.csv", run.t_ns,
                                         run.estimates, run.layout)
                rows.append({"method": method, "config": name, **run.summary, "results_csv": str(path)})
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return rows


def _add_shared(group, parser, *flags, **kw) -> None:
    """Add a flag unless another case already defined it (the cases share the parsers);
    extend the ``choices`` of a shared one."""
    existing = parser._option_string_actions  # argparse keeps no public registry
    act = next((existing[f] for f in flags if f in existing), None)
    if act is None:
        group.add_argument(*flags, **kw)
    elif act.choices is not None and kw.get("choices") is not None:
        act.choices = tuple(dict.fromkeys((*act.choices, *kw["choices"])))


def add_arguments(estimate_parser, compare_parser) -> None:
    """Flags of ``--case son`` (the common ones are defined by :mod:`coopnav.commands.estimate`;
    flags another case already defined with the same meaning are shared)."""
    names = tuple(CONFIGS)
    ge = estimate_parser.add_argument_group("--case son")
    gc = compare_parser.add_argument_group("--case son")
    _add_shared(ge, estimate_parser, "--max-pseudoranges", type=int, default=None, dest="max_pseudoranges",
                help="son: at most K pseudoranges per epoch, the best horizontal geometry (default all)")
    _add_shared(ge, estimate_parser, "--no-los", action="store_true", dest="no_los",
                help="son: do not use the LOS to the father")
    _add_shared(ge, estimate_parser, "--config", choices=names, default=None,
                help="named configuration (son: ins, ins+prK, ins+los+prK, gnss-ins)")
    _add_shared(gc, compare_parser, "--configs", nargs="+", default=None, choices=names,
                help="configurations to compare (default all)")
    for g, p in ((ge, estimate_parser), (gc, compare_parser)):
        _add_shared(g, p, "--no-baro", action="store_true", dest="no_baro", help="son: no barometric altitude")
        _add_shared(g, p, "--no-mag", action="store_true", dest="no_mag", help="never use the magnetometer heading")
        _add_shared(g, p, "--use-fix", action="store_true", dest="use_fix",
                    help="son: the receiver's fix replaces the pseudoranges at epochs with >= 4 satellites")
        _add_shared(g, p, "--no-shadow", action="store_true", dest="no_shadow",
                    help="son: no shadow matching against the flight's city model (map.yaml + gnss0/sky.csv)")
        _add_shared(g, p, "--nlos-sigma", type=float, default=None, dest="nlos_sigma",
                    help="son: map-aided pseudorange weighting, the 1-sigma of a reflection's excess path, m "
                         "(default off; 15 for a street with reflections)")
        _add_shared(g, p, "--nlos-cn0", type=float, default=None, dest="nlos_cn0",
                    help="son: a signal this many dB below the antenna's open-sky C/N0 is taken for a "
                         "reflection and not used (default 10; 0 = off)")
        _add_shared(g, p, "--init", choices=("auto", "fix", "father", "aligned"), default=None,
                    help="son: initialisation from the first fix, the father + LOS, auto (default), or aligned "
                         "(simulation: truth + an error drawn from the aligned covariance)")
        _add_shared(g, p, "--pixel-sigma", type=float, default=None,
                    help="--los truth: pixel noise added to the labels, px (default 0.5)")
        _add_shared(g, p, "--gate-prob", type=float, default=None, help="chi-square gate probability (default 0.999)")


def _opts(args) -> dict:
    keys = ("config", "configs", "max_pseudoranges", "no_los", "los", "seed", "pixel_sigma", "no_baro", "no_mag",
            "use_fix", "no_shadow", "nlos_sigma", "nlos_cn0", "init", "engine", "gate_prob", "output_rate",
            "converge_s", "out")
    return {k: getattr(args, k) for k in keys if hasattr(args, k)}


def estimate_from_args(args) -> dict:
    """Dispatch target of ``coopnav estimate --case son``."""
    return estimate(args.flight, method=args.method, **_opts(args))


def compare_from_args(args) -> list[dict]:
    """Dispatch target of ``coopnav compare --case son``."""
    opts = _opts(args)
    return compare(args.flight, methods=args.methods, configs=opts.pop("configs", None), **opts)

