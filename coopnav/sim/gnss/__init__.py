"""GNSS (GPS L1 C/A) part of the flight simulator: orbits, observables, receiver solutions.

Modules
-------
``almanac``      :class:`Almanac`, :func:`load_almanac`, :func:`satellite_states` (IS-GPS-200
                 Keplerian propagation, vectorised over satellites and epochs).
``atmosphere``   Klobuchar broadcast model, thin-shell pierce points, Saastamoinen + MOPS
                 troposphere.
``masks``        :class:`ElevationMask`, :class:`CanyonMask`.
``observables``  Error parameters, :func:`draw_common_errors`, :func:`simulate_receiver`,
                 :func:`simulate_gnss` -> :class:`RawObservations` + :class:`GnssTruth`.
``solver``       :func:`solve_single_point` -> :class:`FixSolution` (the receiver's own fix).
``relative``     :func:`dgps_baseline`, :func:`cdgps_baseline` -> :class:`RelativeSolution`
                 (UBX-NAV-RELPOSNED fields + NED covariance).

Time and frames
---------------
GPS time is seconds since the GPS epoch (1980-01-06, no leap seconds; :func:`gps_seconds`).
A flight starts at ``t0_gps_s``; epoch and row times ``t_s`` are seconds since then and are
*true* GPS reception times (the simulator's time axis, shared with IMU and truth files). The
receiver clock error appears in the measurements only, not in the time tags. ``e`` is ECEF
(WGS84); elevation/azimuth are in the antenna's local NED; relative solutions are in the
flight's NED (origin) frame.

Observation equations (what the simulator generates, per receiver, epoch ``t``, satellite j)
-----------------------------------------------------------------------------------------
::

    rho   = | R3(w_e tau) p_sv_true(t - tau) - p_rx(t) |,   tau = rho / c   (light time)
    P     = rho + b - (sv_clock_m + dclk) + I + T + mp_P + eps_P                 [m]
    L     = (rho + b - (sv_clock_m + dclk) - I + T + mp_L + eps_L) / lambda + N  [cycles]
    D     = -(rho_dot + b_dot - (sv_clock_drift_m_s + dclk_dot)) / lambda + eps_D [Hz]

``R3(a)`` is the rotation about the ECEF z axis that expresses a vector of the ECEF frame at
transmit time in the ECEF frame at reception (Sagnac / earth rotation during the ~70 ms
flight); ``b`` the receiver clock bias (m); ``sv_clock_m`` the broadcast satellite clock
``c dt_sv`` (af0, af1 and relativistic term) and ``dclk`` its error (common to all receivers);
``p_sv_true = p_sv_broadcast + orbit error`` (common); ``I`` the L1 group delay from one
vertical delay field on a 350 km shell times the obliquity at each ray's pierce point (common,
so nearby receivers see almost the same); ``T`` the zenith delay at the antenna height times the
MOPS mapping function; ``mp`` first-order Gauss-Markov multipath; ``eps`` C/N0-dependent
tracking noise; ``N`` an integer drawn anew for every continuous pass. The carrier phase has the
pseudorange's sign (it grows with range); the Doppler is positive for an approaching satellite.
The atmospheric delays' effect on the transmit time (< 1 mm) is neglected.

The raw table (``gnss0/raw.csv``) and how to reproduce the geometric range
---------------------------------------------------------------------------
``sv_p_e`` / ``sv_v_e`` of a row are the *broadcast* satellite position and velocity at the
true transmit time ``t - tau``, **already expressed in the ECEF frame of the reception time**
``t``: ``sv_p_e = R3(w_e tau) p_sv_broadcast(t - tau)`` (the convention of gnss_lib_py's
measurement frames). Hence, for an antenna at ECEF ``p_rx`` at the row's time ``t``:

    geometric range  = || sv_p_e - p_rx ||            (do NOT add a Sagnac term: it is in sv_p_e)
    line of sight    u = (sv_p_e - p_rx) / || sv_p_e - p_rx ||,  d range / d p_rx = -u^T
    predicted code   P_hat = || sv_p_e - p_rx || + b - sv_clock_m + iono_model_m + tropo_model_m
    range rate       -lambda D + sv_clock_drift_m_s = u . (sv_v_e - v_rx) + b_dot  (+ < 1 cm/s)

This reproduces the simulator's ``rho`` up to the broadcast orbit error along the line of sight
(``GnssTruth.ephemeris_range_m``, ~0.5 m, common to nearby receivers). A filter that
re-estimates the rotation itself must first undo it: the transmit-time-frame position (what
RTKLIB's ``satposs`` returns) is ``R3(-w_e tau) sv_p_e`` with ``tau = || sv_p_e - p_rx || / c``,
and then ``||p_sv - p_rx|| + w_e (x_sv y_rx - y_sv x_rx) / c`` (RTKLIB ``geodist``) gives the
same range to < 1 mm. Applying that Sagnac term on top of ``sv_p_e`` would count it twice
(an error of up to ~40 m). ``iono_model_m``/``tropo_model_m`` are evaluated at the true antenna
position (a receiver uses its estimate; the difference is < 2 cm for height errors < 10 m).

Non-line-of-sight reception in a canyon is optional (``ReceiverErrorParams.nlos_prob``, off by
default): a hidden satellite tracked through a reflection off the opposite wall, its code and
carrier delayed by the extra path, its Doppler left at the direct path's.

Not modelled: cycle slips inside a pass, diffraction as a tracking effect (only a C/N0 loss
near an edge), group delays (TGD), L2/L5, receiver time-tag errors.
"""

from .almanac import (
    F_L1,
    LAMBDA_L1,
    Almanac,
    gps_seconds,
    load_almanac,
    rotate_earth,
    satellite_states,
)
from .masks import CanyonMask, ElevationMask, VisibilityMask
from .observables import (
    RAW_COLUMNS,
    CommonErrors,
    ConstellationErrorParams,
    GnssTruth,
    RawObservations,
    ReceiverErrorParams,
    ReceiverInput,
    SimulatedReceiver,
    draw_common_errors,
    simulate_gnss,
    simulate_receiver,
)
from .relative import (
    CARR_FIXED,
    CARR_FLOAT,
    CARR_NONE,
    RelativeParams,
    RelativeSolution,
    cdgps_baseline,
    dgps_baseline,
)
from .solver import FixSolution, SolverParams, solve_single_point

__all__ = [
    "F_L1",
    "LAMBDA_L1",
    "Almanac",
    "gps_seconds",
    "load_almanac",
    "rotate_earth",
    "satellite_states",
    "CanyonMask",
    "ElevationMask",
    "VisibilityMask",
    "RAW_COLUMNS",
    "CommonErrors",
    "ConstellationErrorParams",
    "GnssTruth",
    "RawObservations",
    "ReceiverErrorParams",
    "ReceiverInput",
    "SimulatedReceiver",
    "draw_common_errors",
    "simulate_gnss",
    "simulate_receiver",
    "CARR_FIXED",
    "CARR_FLOAT",
    "CARR_NONE",
    "RelativeParams",
    "RelativeSolution",
    "cdgps_baseline",
    "dgps_baseline",
    "FixSolution",
    "SolverParams",
    "solve_single_point",
]
