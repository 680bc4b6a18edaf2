"""Tightly coupled GNSS pseudorange rate (Doppler) with the receiver clock drift state.

``ρ̇̂ = eᵀ (v_sv' − v_rx) / (1 + (eᵀ v_sv' − Ω_ie eᵀ [y_sv', −x_sv', 0]) / c) + ḋ_clk − sat_clock_rate``

with the measured rate ``ρ̇ = −λ_L1 · doppler``, the receiver antenna ``p_rx = p_e0 + C_en (p_n
+ C_nb r_b)`` and its velocity ``v_rx = C_en (v_n + C_nb (ω_b × r_b))`` in ECEF (the earth rate
in ``ω_b`` is neglected: 1e-6 m/s at a 10 cm lever arm), ``e`` the unit vector receiver →
satellite, and the satellite position and velocity (given at transmit time, in the ECEF frame
of that time) rotated into the ECEF frame of the reception by ``R3(Ω_ie τ)``, ``τ = |p_sv −
p_rx|/c`` (primes). The denominator is the first-order transmit-time and frame-rotation
correction of the range rate (≤ 1 cm/s); the Jacobian keeps its dominant terms: velocity
(``−eᵀ C_en / den``), attitude through the lever-arm velocity and the lever-arm position, the
position through the change of ``e`` (``−(I − e eᵀ) w / r``, 4e-5 (m/s)/m at 800 m/s), and
the clock drift (1).

The receiver velocity is what code-based GNSS/INS lacks in a street canyon: two satellites
give the velocity in their two directions to a few cm/s at every epoch, with no near-constant
error comparable to the pseudoranges' metres (broadcast clock drift < 1 cm/s, iono rate mm/s).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from filters.models import Linearization, ModelContext
from filters.models.pseudorange import C_LIGHT, OMEGA_IE, EcefOrigin
from filters.so3 import skew

__all__ = ["PseudorangeRate", "pseudorange_rate", "LAMBDA_L1"]

LAMBDA_L1 = C_LIGHT / 1575.42e6  #: GPS L1 carrier wavelength, m


def _finite(name: str, value) -> float:
    x = float(value)
    if not math.isfinite(x):
        raise ValueError(f"PseudorangeRate.{name}: not finite ({value!r})")
    return x


def _vec3(name: str, value) -> np.ndarray:
    a = np.array(value, dtype=float)
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise ValueError(f"PseudorangeRate.{name}: expected a finite (3,) array, got shape {a.shape}")
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)  # arrays: compare fields explicitly
class PseudorangeRate:
    """One satellite's pseudorange rate.

    Parameters
    ----------
    t : float
        Reception time, s.
    sv_id : str
        Satellite id, e.g. ``"G05"``.
    rate_mps : float
        Measured pseudorange rate ``−λ·doppler``, m/s.
    sat_p_e, sat_v_e : array_like, shape (3,)
        Satellite position (m) and velocity (m/s) at transmit time, ECEF frame of that time.
    sat_clock_rate_mps : float
        Rate of the satellite clock offset ``c·dδt_sv/dt``, m/s (subtracted).
    sigma_mps : float
        Standard deviation of the remaining error, m/s (> 0).
    lever_arm_b : array_like, shape (3,), optional
        Antenna position relative to the IMU, body axes, m.
    """

    t: float
    sv_id: str
    rate_mps: float
    sat_p_e: np.ndarray
    sat_v_e: np.ndarray
    sat_clock_rate_mps: float
    sigma_mps: float
    lever_arm_b: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def __post_init__(self) -> None:
        object.__setattr__(self, "t", _finite("t", self.t))
        if not isinstance(self.sv_id, str) or not self.sv_id:
            raise ValueError(f"PseudorangeRate.sv_id: expected a non-empty str, got {self.sv_id!r}")
        object.__setattr__(self, "rate_mps", _finite("rate_mps", self.rate_mps))
        sat = _vec3("sat_p_e", self.sat_p_e)
        if float(np.linalg.norm(sat)) < 6.4e6:
            raise ValueError("PseudorangeRate.sat_p_e: satellite inside the earth (not ECEF metres?)")
        object.__setattr__(self, "sat_p_e", sat)
        object.__setattr__(self, "sat_v_e", _vec3("sat_v_e", self.sat_v_e))
        object.__setattr__(self, "sat_clock_rate_mps", _finite("sat_clock_rate_mps", self.sat_clock_rate_mps))
        s = _finite("sigma_mps", self.sigma_mps)
        if not s > 0.0:
            raise ValueError(f"PseudorangeRate.sigma_mps: must be > 0, got {self.sigma_mps!r}")
        object.__setattr__(self, "sigma_mps", s)
        object.__setattr__(self, "lever_arm_b", _vec3("lever_arm_b", self.lever_arm_b))


def _rot3(angle: float, x: np.ndarray) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([c * x[0] + s * x[1], -s * x[0] + c * x[1], x[2]])


def pseudorange_rate(state, meas, layout, ctx: ModelContext) -> Linearization:
    """Pseudorange rate (Doppler).

    Parameters
    ----------
    state : filters.ins.NavState
        Receiver's nominal state (``clock_drift_mps`` used).
    meas : PseudorangeRate
    layout : filters.errorstate.StateLayout
        Must contain ``clock_drift``.
    ctx : ModelContext
        ``ecef`` must be an :class:`~filters.models.pseudorange.EcefOrigin`; ``w_ib_b`` gives
        the lever-arm velocity (the gyro bias is neglected there: 2e-4 m/s).

    Returns
    -------
    Linearization
        ``y`` (1,) m/s; ``H`` (1, n) on δp, δv, δθ and δḋ_clk; ``R`` = σ².
    """
    ecef = ctx.ecef
    if not isinstance(ecef, EcefOrigin):
        raise ValueError("ctx.ecef: the pseudorange-rate model needs an EcefOrigin")
    k_drift = layout.index("clock_drift")
    C = state.C_nb
    r_b = meas.lever_arm_b
    Cr = C @ r_b
    vl_n = C @ np.cross(np.asarray(ctx.w_ib_b, dtype=float), r_b)  # lever-arm velocity, n
    C_en = ecef.C_en
    p_rx = ecef.p_e0 + C_en @ (state.p_n + Cr)
    v_rx = C_en @ (state.v_n + vl_n)
    tau = float(np.linalg.norm(meas.sat_p_e - p_rx)) / C_LIGHT
    s = _rot3(OMEGA_IE * tau, meas.sat_p_e)
    vs = _rot3(OMEGA_IE * tau, meas.sat_v_e)
    d = s - p_rx
    r = float(np.linalg.norm(d))
    e = d / r
    w = vs - v_rx
    den = 1.0 + (e @ vs - OMEGA_IE * (e @ np.array([s[1], -s[0], 0.0]))) / C_LIGHT
    rate_hat = (e @ w) / den + state.clock_drift_mps - meas.sat_clock_rate_mps
    y = np.array([meas.rate_mps - rate_hat])
    g_v = -(e / den) @ C_en  # ∂/∂v_n
    g_p = (-(w - (e @ w) * e) / (r * den)) @ C_en  # ∂/∂p_n through e
    H = np.zeros((1, layout.dim))
    H[0, layout.p] = g_p
    H[0, layout.v] = g_v
    # C_nb = exp(δθ) Ĉ: δ(C r) = −[C r×] δθ, δ(C (ω×r)) = −[C (ω×r)×] δθ
    H[0, layout.att] = -g_p @ skew(Cr) - g_v @ skew(vl_n)
    H[0, k_drift] = 1.0
    return Linearization(y, H, np.array([[meas.sigma_mps**2]]), "prr", meas.sv_id)
