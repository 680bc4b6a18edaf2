"""Tightly coupled GNSS code pseudorange with receiver clock states and Sagnac correction.

``ρ̂ = |p_sv − p_rx| + (Ω_ie/c)(x_sv y_rx − y_sv x_rx) + b_clk − sat_clock_m + iono_m + tropo_m``

with the receiver antenna ``p_rx = p_e0 + C_en (p_n + C_nb r_b)`` in ECEF. The satellite
position is the one at transmit time in the ECEF frame of that time; the Sagnac term is the
first-order form of rotating it into the ECEF frame of the reception time (the neglected
second-order term is below 1 mm). The clock bias ``b_clk`` (m) is the layout's
``clock_bias`` error state; a layout without it is an error. A layout with a Gauss–Markov
block ``pr_bias_block(sv_id)`` (1 state, m) adds that satellite's near-constant range error
(orbit/clock, or whatever part of the atmosphere residuals is not modelled below) to ``ρ̂``:
``+ b_sv``, Jacobian 1. Blocks ``"pr_iono_scale"`` and ``"pr_tropo_scale"`` (1 state each,
dimensionless) are the residuals of the broadcast ionosphere and troposphere models as one
relative error shared by every satellite: ``+ k_iono·iono_m + k_tropo·tropo_m`` — the
broadcast-iono residual is mostly one vertical error seen through each ray's obliquity (the
model delay carries that obliquity), the tropo residual one zenith error through the mapping.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from filters.models import Linearization, ModelContext
from filters.so3 import skew

__all__ = ["EcefOrigin", "pseudorange", "pr_bias_block", "open_sky_cn0", "IONO_SCALE", "TROPO_SCALE", "OMEGA_IE",
           "C_LIGHT"]

#: optional Gauss–Markov block: relative error of the broadcast iono model, common to all satellites
IONO_SCALE = "pr_iono_scale"
#: optional Gauss–Markov block: relative error of the troposphere model, common to all satellites
TROPO_SCALE = "pr_tropo_scale"

OMEGA_IE = 7.2921151467e-5  #: earth rotation rate (IS-GPS-200), rad/s
C_LIGHT = 299792458.0  #: speed of light, m/s


def open_sky_cn0(elevation, zenith_dbhz: float, horizon_dbhz: float) -> np.ndarray:
    """Open-sky C/N0 of a receiver and antenna against elevation, dB-Hz.

    ``C/N0(el) = C_z − (C_z − C_h) ζ²`` with ``ζ = 1 − el/(π/2)`` the normalised zenith angle
    (el clipped to [0, π/2]): the antenna gain pattern of a patch antenna, flat near zenith and
    falling towards the horizon. The simulator draws its signals from it; the son filter
    compares a tracked signal's C/N0 with it to recognise a reflection (a non-line-of-sight
    signal arrives several dB weaker than a direct one at the same elevation).

    Parameters
    ----------
    elevation : array_like
        rad.
    zenith_dbhz, horizon_dbhz : float
        C/N0 at 90° and 0° elevation, dB-Hz.

    Returns
    -------
    ndarray
        Same shape as ``elevation``, dB-Hz.
    """
    z = 1.0 - np.clip(np.asarray(elevation, float), 0.0, np.pi / 2) / (np.pi / 2)
    return zenith_dbhz - (zenith_dbhz - horizon_dbhz) * z**2


@dataclass(frozen=True, eq=False)  # arrays: compare fields explicitly
class EcefOrigin:
    """Placement of the fixed NED frame ``n`` in ECEF: ``p_e = p_e0 + C_en @ p_n``.

    Parameters
    ----------
    C_en : array_like, shape (3, 3)
        Rotation NED→ECEF at the origin.
    p_e0 : array_like, shape (3,)
        ECEF position of the origin, m.
    """

    C_en: np.ndarray
    p_e0: np.ndarray

    def __post_init__(self) -> None:
        C = np.array(self.C_en, dtype=float)
        if C.shape != (3, 3) or not np.all(np.isfinite(C)):
            raise ValueError("C_en: expected a finite (3, 3) array")
        if np.max(np.abs(C @ C.T - np.eye(3))) > 1e-6 or np.linalg.det(C) < 0.0:
            raise ValueError("C_en: not a rotation matrix")
        p = np.array(self.p_e0, dtype=float)
        if p.shape != (3,) or not np.all(np.isfinite(p)):
            raise ValueError("p_e0: expected a finite (3,) array")
        if not 6.3e6 < float(np.linalg.norm(p)) < 6.5e6:
            raise ValueError("p_e0: not on the earth's surface (ECEF metres expected)")
        C.setflags(write=False)
        p.setflags(write=False)
        object.__setattr__(self, "C_en", C)
        object.__setattr__(self, "p_e0", p)


def pr_bias_block(sv_id: str) -> str:
    """Name of the optional Gauss–Markov block of satellite ``sv_id``'s range bias."""
    return f"pr_bias:{sv_id}"


def pseudorange(state, meas, layout, ctx: ModelContext) -> Linearization:
    """Code pseudorange.

    Parameters
    ----------
    state : filters.ins.NavState
        Receiver's nominal state (``clock_bias_m`` used).
    meas : filters.measurements.Pseudorange
    layout : filters.errorstate.StateLayout
        Must contain ``clock_bias``.
    ctx : ModelContext
        ``ecef`` must be an :class:`EcefOrigin`; ``blocks`` holds the satellite's range bias
        when the layout has its block.

    Returns
    -------
    Linearization
        ``y`` (1,) m; ``H`` (1, n) on δp, δθ (lever arm) and δb_clk; ``R`` = σ².
    """
    ecef = ctx.ecef
    if not isinstance(ecef, EcefOrigin):
        raise ValueError("ctx.ecef: the pseudorange model needs an EcefOrigin")
    k_clk = layout.index("clock_bias")
    C = state.C_nb
    Cr = C @ meas.lever_arm_b
    p_rx = ecef.p_e0 + ecef.C_en @ (state.p_n + Cr)
    s = meas.sat_p_e
    d = s - p_rx
    r_geo = float(np.linalg.norm(d))
    k = OMEGA_IE / C_LIGHT
    sagnac = k * (s[0] * p_rx[1] - s[1] * p_rx[0])
    rho_hat = (r_geo + sagnac + state.clock_bias_m - meas.sat_clock_m
               + meas.iono_m + meas.tropo_m)
    y = np.array([meas.rho_m - rho_hat])
    g = -d / r_geo + k * np.array([-s[1], s[0], 0.0])  # ∂ρ̂/∂p_rx
    gC = g @ ecef.C_en
    H = np.zeros((1, layout.dim))
    H[0, layout.p] = gC
    H[0, layout.att] = -gC @ skew(Cr)
    H[0, k_clk] = 1.0
    name = pr_bias_block(meas.sv_id)
    if layout.has_block(name):
        y[0] -= float(ctx.blocks[name][0])
        H[0, layout.block(name)] = 1.0
    for name, delay in ((IONO_SCALE, meas.iono_m), (TROPO_SCALE, meas.tropo_m)):
        if layout.has_block(name):
            y[0] -= float(ctx.blocks[name][0]) * delay
            H[0, layout.block(name)] = delay
    return Linearization(y, H, np.array([[meas.sigma_m**2]]), "pr", meas.sv_id)
