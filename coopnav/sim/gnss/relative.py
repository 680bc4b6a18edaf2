"""Relative positioning base -> rover from two raw tables: DGPS (code) and CDGPS (fixed carrier).

Both solve, per common epoch, for the baseline ``b_e = p_rover - p_base`` (ECEF) from
*between-receiver single differences* plus one differential clock unknown, with a diagonal
weight per satellite. This is algebraically identical to the double-difference least-squares
solution with the full (correlated) double-difference covariance — the clock unknown plays the
part of the reference satellite — and everything common to the two receivers cancels
(satellite clock and orbit, ionosphere and troposphere over a short baseline). The model
delays of each table are still applied, so the troposphere difference due to a height
difference between the two antennas is removed. The geometry is exact (no linearisation of the
baseline): ``SD_j = |s_rj - (p_b + b)| - |s_bj - p_b|`` with each receiver's own satellite
positions (reception-time frame, see :mod:`coopnav.sim.gnss`); the base position ``p_b`` is the
base's own single-point fix (moving-base mode), whose few-metre error changes the baseline by
< 0.1 mm per 100 m.

DGPS uses carrier-smoothed code (Hatch filter, window ``smoothing_window_s`` = 60 s, restarted
with every new pass), as DGPS receivers do; its weights follow the smoothed noise: white
thermal noise shrinks by ``1 / (2M - 1)`` and the Gauss-Markov multipath by the exponential
filter's factor for the assumed ``multipath_tau_s``.

CDGPS uses the carrier phase with the integer ambiguities *fixed to their true values*: in
simulation a satellite counts as fixed once both receivers have tracked it continuously for
``min_lock_s`` (a stand-in for a successful LAMBDA search, which for a low-cost single-frequency
receiver with 6+ satellites takes a few epochs). The true integers come from each receiver's
:class:`~coopnav.sim.gnss.observables.GnssTruth`. A satellite just acquired (or re-acquired,
with a new ambiguity) is excluded until fixed. With fewer than 4 fixed satellites the epoch
falls back to the DGPS solution (``carr_soln = 0``) or is invalid. Float solutions
(``carr_soln = 1``) are not simulated.

The output mirrors UBX-NAV-RELPOSNED, in the flight's NED (origin) frame, plus the full 3x3
NED covariance the filters need.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

from coopnav.geodesy import Origin

from .almanac import LAMBDA_L1
from .observables import GnssTruth, RawObservations
from .solver import SolverParams, epoch_grid, solve_single_point

__all__ = ["RelativeParams", "RelativeSolution", "dgps_baseline", "cdgps_baseline",
           "CARR_NONE", "CARR_FLOAT", "CARR_FIXED"]

CARR_NONE, CARR_FLOAT, CARR_FIXED = 0, 1, 2  #: UBX-NAV-RELPOSNED carrSoln values
_ITER = 4  # the SD model is nearly linear in b (curvature b^2 / rho ~ 1e-4 m): 3 suffice


def _readonly(a) -> np.ndarray:
    a = np.array(a, copy=True)
    a.setflags(write=False)
    return a


@dataclass(frozen=True)
class RelativeParams:
    """Error model and options of the relative solvers.

    Parameters
    ----------
    code_sigma_45_m, code_multipath_zenith_m : float
        Per-receiver code noise at 45 dB-Hz and code multipath at zenith (/ sin el), m.
    phase_sigma_45_m, phase_noise_floor_m, phase_multipath_zenith_m : float
        Carrier thermal noise at 45 dB-Hz, noise floor (in quadrature) and multipath at
        zenith, m.
    multipath_tau_s : float
        Assumed code-multipath correlation time, s (for the smoothed-code variance).
    smoothing_window_s : float
        Hatch-filter window of the carrier-smoothed code used by DGPS, s (0: raw code).
    min_lock_s : float
        Continuous tracking by both receivers before a satellite's ambiguity counts as fixed, s.
    min_sv : int
        Satellites needed for a solution (>= 4: baseline + differential clock).
    fallback_to_dgps : bool
        CDGPS epochs with too few fixed satellites use the code solution.
    """

    code_sigma_45_m: float = 0.26
    code_multipath_zenith_m: float = 0.2
    phase_sigma_45_m: float = 0.0007
    phase_noise_floor_m: float = 0.0025
    phase_multipath_zenith_m: float = 0.003
    multipath_tau_s: float = 15.0
    smoothing_window_s: float = 60.0
    min_lock_s: float = 5.0
    min_sv: int = 4
    fallback_to_dgps: bool = True

    def __post_init__(self) -> None:
        for name in ("code_sigma_45_m", "phase_sigma_45_m"):
            v = getattr(self, name)
            if not np.isfinite(v) or v <= 0.0:
                raise ValueError(f"{name}: {v} must be finite and > 0")
        for name in ("code_multipath_zenith_m", "phase_multipath_zenith_m", "min_lock_s",
                     "smoothing_window_s", "phase_noise_floor_m"):
            v = getattr(self, name)
            if not np.isfinite(v) or v < 0.0:
                raise ValueError(f"{name}: {v} must be finite and >= 0")
        if not np.isfinite(self.multipath_tau_s) or self.multipath_tau_s <= 0.0:
            raise ValueError(f"multipath_tau_s: {self.multipath_tau_s} must be > 0")
        if int(self.min_sv) < 4:
            raise ValueError(f"min_sv: {self.min_sv} < 4 (baseline and clock need 4)")


@dataclass(frozen=True)
class RelativeSolution:
    """Per-epoch relative position rover - base (``relative/<base>__<rover>.csv``).

    Fields follow UBX-NAV-RELPOSNED (SI units, flight NED frame). K entries each; where
    ``rel_pos_valid`` is False the floats are NaN.

    Attributes
    ----------
    t_s : (K,)
    rel_pos_n, rel_pos_e, rel_pos_d : (K,)
        Baseline, m.
    rel_pos_length : (K,)
        Its length, m.
    rel_pos_heading : (K,)
        Its azimuth atan2(E, N) in [0, 2 pi), rad.
    acc_n, acc_e, acc_d, acc_length, acc_heading : (K,)
        1-sigma, m (heading: rad).
    carr_soln : (K,) int
        0 none / DGPS, 1 float, 2 fixed.
    rel_pos_valid : (K,) bool
    num_sv : (K,) int
        Satellites used.
    cov_nn, cov_ne, cov_nd, cov_ee, cov_ed, cov_dd : (K,)
        Baseline covariance in NED, m^2.
    """

    t_s: np.ndarray
    rel_pos_n: np.ndarray
    rel_pos_e: np.ndarray
    rel_pos_d: np.ndarray
    rel_pos_length: np.ndarray
    rel_pos_heading: np.ndarray
    acc_n: np.ndarray
    acc_e: np.ndarray
    acc_d: np.ndarray
    acc_length: np.ndarray
    acc_heading: np.ndarray
    carr_soln: np.ndarray
    rel_pos_valid: np.ndarray
    num_sv: np.ndarray
    cov_nn: np.ndarray
    cov_ne: np.ndarray
    cov_nd: np.ndarray
    cov_ee: np.ndarray
    cov_ed: np.ndarray
    cov_dd: np.ndarray

    def __post_init__(self) -> None:
        for f in fields(self):
            object.__setattr__(self, f.name, _readonly(getattr(self, f.name)))

    @property
    def rel_pos_ned(self) -> np.ndarray:
        """Baseline as (K, 3), m."""
        return np.stack([self.rel_pos_n, self.rel_pos_e, self.rel_pos_d], axis=-1)

    @property
    def cov_ned(self) -> np.ndarray:
        """Covariance as (K, 3, 3), m^2."""
        c = np.empty(self.t_s.shape + (3, 3))
        c[:, 0, 0], c[:, 1, 1], c[:, 2, 2] = self.cov_nn, self.cov_ee, self.cov_dd
        c[:, 0, 1] = c[:, 1, 0] = self.cov_ne
        c[:, 0, 2] = c[:, 2, 0] = self.cov_nd
        c[:, 1, 2] = c[:, 2, 1] = self.cov_ed
        return c


class _Pair:
    """Base and rover tables laid out on the rover's epoch grid and a common satellite axis."""

    def __init__(self, base: RawObservations, rover: RawObservations,
                 t_s: np.ndarray | None):
        t_grid, _, _, _, _ = epoch_grid(rover, t_s)
        sv_ids = np.union1d(np.unique(base.sv_id), np.unique(rover.sv_id))
        self.t_s = t_grid
        self.shape = (t_grid.size, sv_ids.size)
        self.sv_ids = sv_ids
        self.cells = {}
        for tag, raw in (("b", base), ("r", rover)):
            _, _, k, _, rows = epoch_grid(raw, t_grid)
            s = np.searchsorted(sv_ids, raw.sv_id[rows])
            self.cells[tag] = (k, s, rows)

    def grid(self, tag: str, values: np.ndarray, fill=np.nan) -> np.ndarray:
        k, s, rows = self.cells[tag]
        v = np.asarray(values)[rows]
        out = np.full(self.shape + v.shape[1:], fill, dtype=float)
        out[k, s] = v
        return out

    def present(self, tag: str) -> np.ndarray:
        k, s, _ = self.cells[tag]
        out = np.zeros(self.shape, bool)
        out[k, s] = True
        return out


def _base_position(base: RawObservations, pair: _Pair, base_p_e, solver: SolverParams):
    if base_p_e is not None:
        p = np.asarray(base_p_e, float)
        if p.shape != (3,) or not np.all(np.isfinite(p)):
            raise ValueError(f"base_p_e: expected a finite ECEF position (3,), got {p.shape}")
        return np.broadcast_to(p, (pair.t_s.size, 3)).copy(), np.ones(pair.t_s.size, bool)
    fix = solve_single_point(base, solver, t_s=pair.t_s)
    return np.where(fix.valid[:, None], fix.p_e, 0.0), fix.valid


def _solve_sd(y, W, used, sv_b, sv_r, p_b, ok):
    """Batched LS for (b_e, clock) from single differences; returns b (K,3), P (K,3,3)."""
    K, S = used.shape
    x = np.zeros((K, 4))
    rho_b = np.linalg.norm(sv_b - p_b[:, None, :], axis=-1)
    for _ in range(_ITER):
        los = sv_r - (p_b + x[:, :3])[:, None, :]
        r = np.linalg.norm(los, axis=-1)
        r = np.where(used, r, 1.0)
        u = los / r[..., None]
        H = np.concatenate([-u, np.ones((K, S, 1))], axis=-1)
        res = np.where(used, y - (r - rho_b + x[:, None, 3]), 0.0)
        N = np.einsum("ksi,ks,ksj->kij", H, W, H)
        g = np.einsum("ksi,ks,ks->ki", H, W, res)
        N = np.where(ok[:, None, None], N, np.eye(4))
        g = np.where(ok[:, None], g, 0.0)
        x = x + np.linalg.solve(N, g[..., None])[..., 0]
    los = sv_r - (p_b + x[:, :3])[:, None, :]
    r = np.where(used, np.linalg.norm(los, axis=-1), 1.0)
    res = np.where(used, y - (r - rho_b + x[:, None, 3]), 0.0)
    P = np.linalg.inv(N)
    dof = used.sum(axis=1) - 4
    s0sq = np.divide(np.einsum("ks,ks,ks->k", res, W, res), dof, out=np.ones(K),
                     where=dof > 0)
    P = P * np.maximum(1.0, s0sq)[:, None, None]
    return x[:, :3], P[:, :3, :3]


def _pack(t_s, b_e, P_e, ok, carr, num_sv, origin: Origin) -> RelativeSolution:
    C_ne = origin.C_en.T
    b_n = b_e @ C_ne.T
    P_n = C_ne @ P_e @ C_ne.T
    n, e, d = b_n[:, 0], b_n[:, 1], b_n[:, 2]
    length = np.linalg.norm(b_n, axis=1)
    heading = np.mod(np.arctan2(e, n), 2.0 * np.pi)
    u = b_n / np.where(length > 0, length, 1.0)[:, None]
    var_len = np.einsum("ki,kij,kj->k", u, P_n, u)
    h2 = np.maximum(n**2 + e**2, 1e-12)
    J = np.stack([-e / h2, n / h2], axis=-1)
    var_head = np.einsum("ki,kij,kj->k", J, P_n[:, :2, :2], J)
    nan = np.where(ok, 1.0, np.nan)
    return RelativeSolution(
        t_s=t_s, rel_pos_n=n * nan, rel_pos_e=e * nan, rel_pos_d=d * nan,
        rel_pos_length=length * nan, rel_pos_heading=heading * nan,
        acc_n=np.sqrt(P_n[:, 0, 0]) * nan, acc_e=np.sqrt(P_n[:, 1, 1]) * nan,
        acc_d=np.sqrt(P_n[:, 2, 2]) * nan, acc_length=np.sqrt(var_len) * nan,
        acc_heading=np.sqrt(var_head) * nan, carr_soln=np.where(ok, carr, CARR_NONE),
        rel_pos_valid=ok, num_sv=np.where(ok, num_sv, 0),
        cov_nn=P_n[:, 0, 0] * nan, cov_ne=P_n[:, 0, 1] * nan, cov_nd=P_n[:, 0, 2] * nan,
        cov_ee=P_n[:, 1, 1] * nan, cov_ed=P_n[:, 1, 2] * nan, cov_dd=P_n[:, 2, 2] * nan,
    )


def _rcv_var(raw: RawObservations, sigma_45: float, mp_zenith: float,
             floor: float = 0.0) -> np.ndarray:
    sin_el = np.sin(np.maximum(raw.elevation, np.radians(3.0)))
    return ((sigma_45 * 10.0 ** ((45.0 - raw.cn0_dbhz) / 20.0)) ** 2 + floor**2
            + (mp_zenith / sin_el) ** 2)


def _hatch(code: np.ndarray, phase_m: np.ndarray, lock: np.ndarray, present: np.ndarray,
           t_s: np.ndarray, window_s: float):
    """Carrier-smoothed code on a (K, S) grid; restarts at every new pass or gap.

    Returns the smoothed code and the filter length M used at each cell (1 = raw code).
    """
    K, S = code.shape
    dt = np.median(np.diff(t_s)) if K > 1 else 1.0
    m_max = max(1.0, window_s / dt) if window_s > 0 else 1.0
    out = np.where(present, code, np.nan)
    M = np.ones((K, S))
    n = np.zeros(S)
    for k in range(K):
        cont = present[k] & (n > 0)
        if k > 0:
            # same pass: tracked at the previous epoch and the lock time kept growing
            cont &= present[k - 1] & (lock[k] > lock[k - 1])
        n = np.where(present[k], np.where(cont, n + 1.0, 1.0), 0.0)
        m = np.minimum(np.maximum(n, 1.0), m_max)
        if k > 0:
            pred = out[k - 1] + (phase_m[k] - phase_m[k - 1])
            out[k] = np.where(cont, code[k] / m + (1.0 - 1.0 / m) * pred, out[k])
        M[k] = m
    return out, M


def _smoothed_var(raw_var_white, raw_var_mp, M, dt, tau):
    """Variance of an exponential (Hatch) average of white + Gauss-Markov noise."""
    a = 1.0 - 1.0 / M
    phi = np.exp(-dt / tau)
    f_white = 1.0 / (2.0 * M - 1.0)
    f_mp = (1.0 - a) * (1.0 + a * phi) / ((1.0 + a) * (1.0 - a * phi))
    return raw_var_white * f_white + raw_var_mp * f_mp


def _code_problem(base, rover, pair: _Pair, params: RelativeParams):
    corr = {}
    var = {}
    dt = float(np.median(np.diff(pair.t_s))) if pair.t_s.size > 1 else 1.0
    for tag, raw in (("b", base), ("r", rover)):
        code = pair.grid(tag, raw.pseudorange_m)
        present = pair.present(tag)
        if params.smoothing_window_s > 0.0:
            phase = pair.grid(tag, LAMBDA_L1 * raw.carrier_phase_cycles)
            lock = pair.grid(tag, raw.lock_time_s, fill=-1.0)
            code, M = _hatch(code, phase, lock, present, pair.t_s, params.smoothing_window_s)
        else:
            M = np.ones(pair.shape)
        corr[tag] = code + pair.grid(tag, raw.sv_clock_m - raw.iono_model_m - raw.tropo_model_m)
        sin_el = np.sin(np.maximum(pair.grid(tag, raw.elevation, fill=np.pi / 2),
                                   np.radians(3.0)))
        cn0 = pair.grid(tag, raw.cn0_dbhz, fill=45.0)
        v_white = (params.code_sigma_45_m * 10.0 ** ((45.0 - cn0) / 20.0)) ** 2
        v_mp = (params.code_multipath_zenith_m / sin_el) ** 2
        var[tag] = _smoothed_var(v_white, v_mp, M, dt, params.multipath_tau_s)
    used = pair.present("b") & pair.present("r")
    y = np.where(used, corr["r"] - corr["b"], 0.0)
    W = np.where(used, 1.0 / np.where(used, var["r"] + var["b"], 1.0), 0.0)
    return y, W, used


def _sv_positions(base, rover, pair: _Pair):
    return (np.nan_to_num(pair.grid("b", base.sv_p_e)),
            np.nan_to_num(pair.grid("r", rover.sv_p_e)))


def dgps_baseline(base: RawObservations, rover: RawObservations, origin: Origin,
                  params: RelativeParams | None = None, base_p_e: np.ndarray | None = None,
                  t_s: np.ndarray | None = None,
                  solver: SolverParams | None = None) -> RelativeSolution:
    """Code-differential baseline rover - base at each rover epoch.

    Parameters
    ----------
    base, rover : RawObservations
    origin : Origin
        Flight NED origin (output frame).
    params : RelativeParams, optional
    base_p_e : ndarray (3,), optional
        Known static base position (ECEF, m); default: the base's own fix at each epoch.
    t_s : ndarray (K,), optional
        Output epochs (default: the rover table's epochs); matched on integer ns.
    solver : SolverParams, optional
        For the base's single-point fix.

    Returns
    -------
    RelativeSolution
        ``carr_soln`` 0; sigma from the code noise model (scaled a posteriori when larger).
    """
    params = params or RelativeParams()
    pair = _Pair(base, rover, t_s)
    p_b, base_ok = _base_position(base, pair, base_p_e, solver or SolverParams())
    y, W, used = _code_problem(base, rover, pair, params)
    num = used.sum(axis=1)
    ok = base_ok & (num >= params.min_sv)
    sv_b, sv_r = _sv_positions(base, rover, pair)
    b_e, P_e = _solve_sd(y, W, used, sv_b, sv_r, p_b, ok)
    return _pack(pair.t_s, b_e, P_e, ok, np.full(pair.t_s.size, CARR_NONE), num, origin)


def cdgps_baseline(base: RawObservations, rover: RawObservations, origin: Origin,
                   base_truth: GnssTruth, rover_truth: GnssTruth,
                   params: RelativeParams | None = None, base_p_e: np.ndarray | None = None,
                   t_s: np.ndarray | None = None,
                   solver: SolverParams | None = None) -> RelativeSolution:
    """Carrier-phase baseline with ambiguities fixed to the simulation's true integers.

    Parameters
    ----------
    base, rover : RawObservations
    origin : Origin
    base_truth, rover_truth : GnssTruth
        Their ``ambiguity_cycles`` (aligned with the table rows) are the "fixed" integers.
    params, base_p_e, t_s, solver
        As for :func:`dgps_baseline`.

    Returns
    -------
    RelativeSolution
        ``carr_soln`` 2 where >= ``min_sv`` satellites are fixed; else the DGPS solution
        (``carr_soln`` 0) if ``params.fallback_to_dgps``, else invalid.
    """
    params = params or RelativeParams()
    for name, raw, truth in (("base_truth", base, base_truth), ("rover_truth", rover,
                                                                rover_truth)):
        if truth.ambiguity_cycles.shape != raw.t_s.shape:
            raise ValueError(f"{name}: {truth.ambiguity_cycles.shape[0]} ambiguities for "
                             f"{raw.t_s.shape[0]} rows (truth of another table?)")
    pair = _Pair(base, rover, t_s)
    p_b, base_ok = _base_position(base, pair, base_p_e, solver or SolverParams())
    sv_b, sv_r = _sv_positions(base, rover, pair)

    corr, var, lock = {}, {}, {}
    for tag, raw, truth in (("b", base, base_truth), ("r", rover, rover_truth)):
        phase_m = LAMBDA_L1 * (raw.carrier_phase_cycles - truth.ambiguity_cycles)
        corr[tag] = pair.grid(tag, phase_m + raw.sv_clock_m + raw.iono_model_m
                              - raw.tropo_model_m)
        var[tag] = pair.grid(tag, _rcv_var(raw, params.phase_sigma_45_m,
                                           params.phase_multipath_zenith_m,
                                           params.phase_noise_floor_m))
        lock[tag] = pair.grid(tag, raw.lock_time_s, fill=-1.0)
    fixed = ((pair.present("b") & pair.present("r"))
             & (lock["b"] >= params.min_lock_s) & (lock["r"] >= params.min_lock_s))
    y = np.where(fixed, corr["r"] - corr["b"], 0.0)
    W = np.where(fixed, 1.0 / np.where(fixed, var["r"] + var["b"], 1.0), 0.0)
    num_fixed = fixed.sum(axis=1)
    ok_fixed = base_ok & (num_fixed >= params.min_sv)
    b_e, P_e = _solve_sd(y, W, fixed, sv_b, sv_r, p_b, ok_fixed)
    carr = np.full(pair.t_s.size, CARR_FIXED)
    num = num_fixed.copy()
    ok = ok_fixed.copy()
    if params.fallback_to_dgps and not np.all(ok_fixed):
        yc, Wc, used_c = _code_problem(base, rover, pair, params)
        num_c = used_c.sum(axis=1)
        ok_c = base_ok & (num_c >= params.min_sv) & ~ok_fixed
        if np.any(ok_c):
            b_c, P_c = _solve_sd(yc, Wc, used_c, sv_b, sv_r, p_b, ok_c)
            b_e = np.where(ok_c[:, None], b_c, b_e)
            P_e = np.where(ok_c[:, None, None], P_c, P_e)
            carr = np.where(ok_c, CARR_NONE, carr)
            num = np.where(ok_c, num_c, num)
            ok = ok | ok_c
    return _pack(pair.t_s, b_e, P_e, ok, carr, num, origin)
