"""Single-point positioning (SPP) from a raw-observation table: what the receiver's own fix is.

Per epoch, iterative weighted least squares on the corrected pseudoranges
``rho + sv_clock_m - iono_model_m - tropo_model_m = |sv_p_e - x| + b`` (the satellite position
is already in the reception-time ECEF frame, so this *is* the Sagnac-corrected range; see
:mod:`coopnav.sim.gnss`), unknowns the ECEF position ``x`` and the clock bias ``b``; then
velocity and clock drift from the Doppler pseudorange rates
``-lambda D + sv_clock_drift_m_s = u . (v_sv - v) + b_dot`` (linear). All epochs are solved
at once (batched normal equations), so a flight of a few hundred epochs takes milliseconds.

Weights: per-satellite variance (RTKLIB's model, ``rtklib/src/pntpos.c varerr``, with the
receiver part driven by C/N0)::

    sigma^2 = sisre^2 + (iono_fraction * iono_model)^2 + (tropo_sigma * m(el))^2
              + sigma_code(C/N0)^2 + (multipath_zenith / sin el)^2

Reported covariance: the LS estimate's covariance under that error model *with* the
correlations the diagonal weights ignore — the broadcast-iono residual is largely one vertical
error seen through each ray's obliquity (correlation ``iono_correlation``) and the troposphere
error one zenith error times the mapping function — i.e. ``A C A^T`` with ``A`` the LS gain and
``C`` the full covariance, scaled by ``max(1, s0^2)`` (``s0^2`` the a-posteriori variance
factor, only when there is redundancy) so that an inconsistent epoch is not reported with an
optimistic sigma. Without the correlations the horizontal sigma comes out too large and the
vertical one too small. The position sigmas and the velocity are given in the local
NED frame at the fix; PDOP is the unweighted geometry factor.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

from coopnav.geodesy import C_en_at, ecef_to_geodetic

from .almanac import LAMBDA_L1
from .atmosphere import tropo_mapping
from .observables import RawObservations

__all__ = ["SolverParams", "FixSolution", "solve_single_point", "epoch_grid"]

_MAX_ITER = 12
_CONVERGED_M = 1e-4


def _readonly(a) -> np.ndarray:
    a = np.array(a, copy=True)
    a.setflags(write=False)
    return a


@dataclass(frozen=True)
class SolverParams:
    """Error model assumed by the single-point solver (matched to the default receiver).

    Parameters
    ----------
    sisre_m : float
        Broadcast orbit + clock range error, 1-sigma, m.
    iono_fraction : float
        Residual ionosphere as a fraction of the broadcast model delay (default 0.7, the
        simulator's mean residual of its true/model ratio 1.7; RTKLIB's ERR_BRDCI is 0.5).
    iono_correlation : float
        Correlation between satellites of the broadcast-iono residual (in [0, 1]): the
        residual is mostly one vertical error seen through each ray's obliquity.
    tropo_sigma_m : float
        Zenith troposphere model error, m (times the mapping function; fully correlated).
    code_sigma_45_m : float
        Code noise at 45 dB-Hz, m (scaled by 10^((45 - C/N0)/20)).
    code_multipath_zenith_m : float
        Code multipath at zenith, m (divided by sin el).
    prr_sigma_45_m_s : float
        Pseudorange-rate noise at 45 dB-Hz, m/s.
    min_sv : int
        Fewer satellites -> no fix (>= 4).
    """

    sisre_m: float = 0.7
    iono_fraction: float = 0.7
    iono_correlation: float = 0.7
    tropo_sigma_m: float = 0.1
    code_sigma_45_m: float = 0.26
    code_multipath_zenith_m: float = 0.2
    prr_sigma_45_m_s: float = 0.03
    min_sv: int = 4

    def __post_init__(self) -> None:
        for name in ("sisre_m", "iono_fraction", "tropo_sigma_m", "code_multipath_zenith_m"):
            v = getattr(self, name)
            if not np.isfinite(v) or v < 0.0:
                raise ValueError(f"{name}: {v} must be finite and >= 0")
        for name in ("code_sigma_45_m", "prr_sigma_45_m_s"):
            v = getattr(self, name)
            if not np.isfinite(v) or v <= 0.0:
                raise ValueError(f"{name}: {v} must be finite and > 0")
        if not 0.0 <= self.iono_correlation <= 1.0:
            raise ValueError(f"iono_correlation: {self.iono_correlation} outside [0, 1]")
        if int(self.min_sv) < 4:
            raise ValueError(f"min_sv: {self.min_sv} < 4 (position and clock need 4)")


@dataclass(frozen=True)
class FixSolution:
    """Per-epoch single-point fixes (the content of ``gnss0/fix.csv``).

    All arrays have K entries; where ``valid`` is False (fewer than ``min_sv`` satellites)
    the float fields are NaN.

    Attributes
    ----------
    t_s : (K,)
        Epoch, s since flight start.
    valid : (K,) bool
    lat_deg, lon_deg, h_m : (K,)
        Geodetic position (WGS84, ellipsoidal height).
    p_e : (K, 3)
        The same in ECEF, m.
    v_n : (K, 3)
        Velocity in the local NED at the fix, m/s.
    sigma_n, sigma_e, sigma_d : (K,)
        1-sigma position uncertainty in local NED, m.
    sigma_vel : (K,)
        1-sigma per-axis velocity uncertainty, ``sqrt(trace(P_v) / 3)``, m/s.
    num_sv : (K,) int
        Satellites used.
    pdop : (K,)
    clock_bias_m, clock_drift_m_s : (K,)
        Receiver clock estimates, m and m/s.
    """

    t_s: np.ndarray
    valid: np.ndarray
    lat_deg: np.ndarray
    lon_deg: np.ndarray
    h_m: np.ndarray
    p_e: np.ndarray
    v_n: np.ndarray
    sigma_n: np.ndarray
    sigma_e: np.ndarray
    sigma_d: np.ndarray
    sigma_vel: np.ndarray
    num_sv: np.ndarray
    pdop: np.ndarray
    clock_bias_m: np.ndarray
    clock_drift_m_s: np.ndarray

    def __post_init__(self) -> None:
        for f in fields(self):
            object.__setattr__(self, f.name, _readonly(getattr(self, f.name)))


def epoch_grid(raw: RawObservations, t_s: np.ndarray | None = None):
    """Rows of a raw table laid out on an epoch x satellite grid.

    Parameters
    ----------
    raw : RawObservations
    t_s : ndarray (K,), optional
        Epochs to lay out (default: those present in the table). Matching is on integer
        nanoseconds, not on float equality.

    Returns
    -------
    t_s : ndarray (K,)
    sv_ids : ndarray (S,)
        Sorted PRNs present in the table.
    k, s : ndarray (R,)
        Grid cell of each table row kept (rows at epochs not in ``t_s`` are dropped).
    rows : ndarray (R,)
        Index of those rows in the table.
    """
    keys = np.round(raw.t_s * 1e9).astype(np.int64)
    if t_s is None:
        grid_keys = np.unique(keys)
        t_s = grid_keys / 1e9
    else:
        t_s = np.asarray(t_s, float)
        if t_s.ndim != 1 or (t_s.size > 1 and np.any(np.diff(t_s) <= 0)):
            raise ValueError("t_s: expected strictly increasing 1-D epochs")
        grid_keys = np.round(t_s * 1e9).astype(np.int64)
    sv_ids = np.unique(raw.sv_id)
    k = np.searchsorted(grid_keys, keys)
    k_c = np.minimum(k, max(grid_keys.size - 1, 0))
    if grid_keys.size:
        found = grid_keys[k_c] == keys
    else:
        found = np.zeros(keys.shape, bool)
    rows = np.flatnonzero(found)
    s = np.searchsorted(sv_ids, raw.sv_id[rows])
    return t_s, sv_ids, k_c[rows], s, rows


def code_variance(raw_elev, raw_cn0, iono_model, tropo_model, params: SolverParams,
                  include_common: bool = True) -> np.ndarray:
    """Per-row pseudorange variance of the solver's error model, m^2 (the LS weights)."""
    sin_el = np.sin(np.maximum(raw_elev, np.radians(3.0)))
    rcv = (params.code_sigma_45_m * 10.0 ** ((45.0 - raw_cn0) / 20.0)) ** 2 \
        + (params.code_multipath_zenith_m / sin_el) ** 2
    if not include_common:
        return rcv
    return (rcv + params.sisre_m**2 + (params.iono_fraction * iono_model) ** 2
            + (params.tropo_sigma_m * tropo_mapping(raw_elev)) ** 2)


def _grid(shape, k, s, values, fill=np.nan):
    out = np.full(shape + np.shape(values)[1:], fill, dtype=float)
    out[k, s] = values
    return out


_MAX_COND = 1e10  # normal-matrix condition number above which an epoch has no fix
_H_MIN_M, _H_MAX_M = -1000.0, 20000.0  # plausible receiver heights (the fix.csv schema's)
_V_MAX_MPS = 300.0  # plausible speed per axis (the fix.csv schema's; a dynamic-platform model refuses more)


def _batched_solve(N: np.ndarray, g: np.ndarray, ok: np.ndarray):
    """Solve N x = g per epoch where ok; identity elsewhere (x = 0)."""
    n = N.shape[-1]
    N = np.where(ok[:, None, None], N, np.eye(n))
    g = np.where(ok[:, None], g, 0.0)
    x = np.linalg.solve(N, g[..., None])[..., 0]
    return x, N


def solve_single_point(raw: RawObservations, params: SolverParams | None = None,
                       t_s: np.ndarray | None = None) -> FixSolution:
    """Weighted least-squares position/velocity/clock fix at every epoch of a raw table.

    Parameters
    ----------
    raw : RawObservations
    params : SolverParams, optional
    t_s : ndarray (K,), optional
        Epochs to report (default: those present in the table; epochs without rows come out
        invalid).

    Returns
    -------
    FixSolution
    """
    params = params or SolverParams()
    t_grid, sv_ids, k, s, rows = epoch_grid(raw, t_s)
    K, S = t_grid.size, sv_ids.size
    shape = (K, S)
    used = np.zeros(shape, bool)
    used[k, s] = True
    num_sv = used.sum(axis=1)
    ok = num_sv >= params.min_sv

    y = _grid(shape, k, s, raw.pseudorange_m[rows] + raw.sv_clock_m[rows]
              - raw.iono_model_m[rows] - raw.tropo_model_m[rows], 0.0)
    sv_p = _grid(shape, k, s, raw.sv_p_e[rows], 0.0)
    sv_v = _grid(shape, k, s, raw.sv_v_e[rows], 0.0)
    var = code_variance(raw.elevation[rows], raw.cn0_dbhz[rows], raw.iono_model_m[rows],
                        raw.tropo_model_m[rows], params)
    W = _grid(shape, k, s, 1.0 / var, 0.0)  # zero weight = satellite absent

    x = np.zeros((K, 4))
    for _ in range(_MAX_ITER):
        los = sv_p - x[:, None, :3]
        r = np.linalg.norm(los, axis=-1)
        r = np.where(used, r, 1.0)
        u = los / r[..., None]
        H = np.concatenate([-u, np.ones(shape + (1,))], axis=-1)
        res = np.where(used, y - (r + x[:, None, 3]), 0.0)
        N = np.einsum("ksi,ks,ksj->kij", H, W, H)
        g = np.einsum("ksi,ks,ks->ki", H, W, res)
        # a degenerate geometry (four satellites nearly in a plane) has no fix
        ok &= np.linalg.cond(np.where(ok[:, None, None], N, np.eye(4))) < _MAX_COND
        dx, _ = _batched_solve(N, g, ok)
        x = x + dx
        if np.all(np.abs(dx[ok]) < _CONVERGED_M):
            break
    # a receiver reports no fix it cannot vouch for: one that did not converge (and, below, one
    # off the earth's surface or with an implausible velocity: reflected signals in a street can
    # pull a four-satellite solution kilometres away, or to hundreds of m/s)
    ok &= np.all(np.isfinite(x), axis=1) & (np.abs(dx).max(axis=1) < 1.0)

    # Final geometry, residuals and covariance at the solution.
    los = sv_p - x[:, None, :3]
    r = np.where(used, np.linalg.norm(los, axis=-1), 1.0)
    u = los / r[..., None]
    H = np.concatenate([-u, np.ones(shape + (1,))], axis=-1)
    res = np.where(used, y - (r + x[:, None, 3]), 0.0)
    N = np.einsum("ksi,ks,ksj->kij", H, W, H)
    _, N = _batched_solve(N, np.zeros((K, 4)), ok)
    P = np.linalg.inv(N)
    # Sandwich covariance with the correlated parts of the atmospheric residuals: the
    # broadcast-iono error is one vertical error times each ray's obliquity (correlation
    # ``iono_correlation``), the troposphere one zenith error times the mapping function.
    # The common part goes into the clock, the elevation-dependent part into the height,
    # which the diagonal weights alone would spread over all axes.
    A = np.einsum("kij,ksj,ks->kis", P, H, W)  # (K, 4, S) LS gain
    g_i = _grid(shape, k, s, params.iono_fraction * raw.iono_model_m[rows], 0.0)
    g_t = _grid(shape, k, s, params.tropo_sigma_m * tropo_mapping(raw.elevation[rows]), 0.0)
    rho = params.iono_correlation
    Ag_i = np.einsum("kis,ks->ki", A, g_i)
    Ag_t = np.einsum("kis,ks->ki", A, g_t)
    P = (P + rho * (Ag_i[:, :, None] * Ag_i[:, None, :]
                    - np.einsum("kis,ks,kjs->kij", A, g_i**2, A))
         + Ag_t[:, :, None] * Ag_t[:, None, :] - np.einsum("kis,ks,kjs->kij", A, g_t**2, A))
    dof = num_sv - 4
    s0sq = np.divide(np.einsum("ks,ks,ks->k", res, W, res), dof,
                     out=np.ones(K), where=dof > 0)
    P = P * np.maximum(1.0, s0sq)[:, None, None]
    G = np.linalg.inv(_batched_solve(np.einsum("ksi,ks,ksj->kij", H, used.astype(float), H),
                                     np.zeros((K, 4)), ok)[1])
    pdop = np.sqrt(np.trace(G[:, :3, :3], axis1=1, axis2=2))

    # Velocity and clock drift from Doppler (linear LS).
    prr = _grid(shape, k, s, -LAMBDA_L1 * raw.doppler_hz[rows] + raw.sv_clock_drift_m_s[rows],
                0.0)
    sig_prr = params.prr_sigma_45_m_s * 10.0 ** ((45.0 - raw.cn0_dbhz[rows]) / 20.0)
    Wv = _grid(shape, k, s, 1.0 / sig_prr**2, 0.0)
    yv = np.where(used, prr - np.einsum("ksi,ksi->ks", u, sv_v), 0.0)
    Nv = np.einsum("ksi,ks,ksj->kij", H, Wv, H)
    gv = np.einsum("ksi,ks,ks->ki", H, Wv, yv)
    xv, Nv = _batched_solve(Nv, gv, ok)
    resv = np.where(used, yv - np.einsum("ksi,ki->ks", H, xv), 0.0)
    s0v = np.divide(np.einsum("ks,ks,ks->k", resv, Wv, resv), dof,
                    out=np.ones(K), where=dof > 0)
    Pv = np.linalg.inv(Nv) * np.maximum(1.0, s0v)[:, None, None]

    # Invalid epochs sit at the earth's centre; give the conversion a harmless point instead.
    x_safe = np.where(ok[:, None], x[:, :3], np.array([6378137.0, 0.0, 0.0]))
    lat_deg, lon_deg, h_m = ecef_to_geodetic(x_safe)
    ok = ok & (h_m > _H_MIN_M) & (h_m < _H_MAX_M)
    C_en = C_en_at(np.radians(lat_deg), np.radians(lon_deg))
    C_ne = np.swapaxes(C_en, -1, -2)
    P_n = C_ne @ P[:, :3, :3] @ C_en
    Pv_n = C_ne @ Pv[:, :3, :3] @ C_en
    v_n = np.einsum("kij,kj->ki", C_ne, xv[:, :3])
    # a position pulled off by reflections turns the Doppler into a wild velocity as well
    ok = ok & np.all(np.abs(v_n) < _V_MAX_MPS, axis=1)
    nan = np.where(ok, 1.0, np.nan)
    diag = np.sqrt(np.diagonal(P_n, axis1=1, axis2=2))
    return FixSolution(
        t_s=t_grid, valid=ok, lat_deg=lat_deg * nan, lon_deg=lon_deg * nan, h_m=h_m * nan,
        p_e=x[:, :3] * nan[:, None], v_n=v_n * nan[:, None], sigma_n=diag[:, 0] * nan,
        sigma_e=diag[:, 1] * nan, sigma_d=diag[:, 2] * nan,
        sigma_vel=np.sqrt(np.trace(Pv_n, axis1=1, axis2=2) / 3.0) * nan,
        num_sv=num_sv, pdop=pdop * nan, clock_bias_m=x[:, 3] * nan,
        clock_drift_m_s=xv[:, 3] * nan,
    )
