"""Tightly coupled GNSS code pseudorange with receiver clock states and Sagnac correction.

``ρ̂ = |p_sv − p_rx| + (Ω_ie/c)(x_sv y_rx − y_sv x_rx) + b_clk − sat_clock_m + iono_m + tropo_m``

with the receiver antenna ``p_rx = p_e0 + C_en (p_n + C_nb r_b)`` in ECEF. The satellite
position is the one at transmit time in the ECEF frame of that time; the Sagnac term is the
first-order form of rotating it into the ECEF frame of the reception time (the neglected
second-order term is below 1 mm). The clock bias ``b_clk`` (m) is the layout's
``clock_bias`` error state; a layout without it is an error.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from filters.models import Linearization, ModelContext
from filters.so3 import skew

__all__ = ["EcefOrigin", "pseudorange", "OMEGA_IE", "C_LIGHT"]

OMEGA_IE = 7.2921151467e-5  #: earth rotation rate (IS-GPS-200), rad/s
C_LIGHT = 299792458.0  #: speed of light, m/s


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
        ``ecef`` must be an :class:`EcefOrigin`.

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
    return Linearization(y, H, np.array([[meas.sigma_m**2]]), "pr", meas.sv_id)
