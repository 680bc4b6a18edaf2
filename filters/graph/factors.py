"""Measurement factors of the navigation graphs: ``gtsam.CustomFactor`` with analytic Jacobians.

Every model of :mod:`filters.models` has a graph twin here, with the same measurement object as
input and the same prediction; only the sign (GTSAM's error is ``h(x) − z``, the EKF's residual
``z − h(x)``) and the tangent space differ (see :mod:`filters.graph`).

Residual functions
------------------
``*_residual(R, p, v, ...)`` are pure numpy functions of the navigation state *at the
measurement time* — attitude ``R = C_nb`` (3, 3), position ``p = p_n``, velocity ``v = v_n`` —
returning the error and its Jacobian ``J9`` (m, 9) with respect to the navigation-state tangent
``ξ = [ω_b, δp_b, δv_b]`` (right perturbation in body axes: ``R Exp(ω_b)``, ``p + R δp_b``,
``v + R δv_b``, the tangent of ``gtsam.NavState``). They are the tested core.

Where a measurement sits
------------------------
A measurement is attached to the keyframe ``k`` at or before its time (:class:`Anchor`). At the
keyframe itself the factor connects only the variables its model needs (``X(k)``, plus ``V(k)``,
``B(k)``, ``C(k)`` when used) and ``J9`` maps onto them directly (``∂/∂V = J9[:, 6:9] Rᵀ``
because ``V`` is additive in ``n``). Between keyframes the state at the measurement time is the
IMU prediction from the keyframe, ``x_m = pim.predict(x_k, b_k)`` with the preintegration
``pim`` from ``t_k`` to ``t_m`` (GTSAM's, the same model as the IMU factors, first order in the
bias): the factor connects ``X(k), V(k), B(k)`` and its Jacobians are ``J9 · ∂x_m/∂x_k`` and
``J9 · ∂x_m/∂b_k`` (``predict``'s own analytic ``H1``, ``H2``). The preintegration noise over
``t_m − t_k`` is added to the measurement covariance (:func:`offset_covariance`); it is also
in the IMU factor that spans the same samples, a correlation neglected (≤ 1 s of IMU noise).

Noise and robustness
--------------------
Covariances are fixed when a factor is made. The LOS factors fold the uncertainty of the
baseline / the father's position into the 2×2 LOS covariance through the geometry, with the
attitude (and position) estimate at that moment (:func:`chief_los_covariance`,
:func:`father_los_covariance`), as the EKF does at its update. Where the EKF χ²-gates, the graph
uses a robust kernel (:func:`noise_model`): Huber (default) or Cauchy on the whitened residual
norm, with the threshold ``k = √χ²_p(m)`` of the measurement's dimension ``m`` (``p = 0.99``:
1 % of consistent measurements are slightly down-weighted). A measurement whose final whitened
residual exceeds the EKF's gate is counted as *rejected* (down-weighted) by the solvers.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import gtsam
import numpy as np
from gtsam.symbol_shorthand import B, X
from gtsam.symbol_shorthand import V as VEL
from scipy.stats import chi2

from filters.errorstate import StateLayout
from filters.measurements import tangent_basis
from filters.models import ModelContext
from filters.models.doppler import pseudorange_rate
from filters.models.mag import wrap_angle
from filters.models.pseudorange import C_LIGHT, OMEGA_IE


def skew(v) -> np.ndarray:
    """``[v×]`` of a 3-vector (inline: ``filters.so3.skew`` validates and broadcasts, which costs
    more than the rest of a factor's error function)."""
    x, y, z = float(v[0]), float(v[1]), float(v[2])
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def _cross(a, b) -> np.ndarray:
    ax, ay, az = float(a[0]), float(a[1]), float(a[2])
    bx, by, bz = float(b[0]), float(b[1]), float(b[2])
    return np.array([ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx])

__all__ = [
    "clock_key",
    "drift_key",
    "Anchor",
    "gaussian",
    "noise_model",
    "offset_covariance",
    "chief_los_residual",
    "chief_los_covariance",
    "father_los_residual",
    "father_los_covariance",
    "mag_residual",
    "baro_residual",
    "gnss_position_residual",
    "gnss_velocity_residual",
    "pseudorange_residual",
    "MeasurementFactor",
    "chief_los_factor",
    "father_los_factor",
    "mag_factor",
    "baro_factor",
    "gnss_position_factor",
    "gnss_velocity_factor",
    "pseudorange_factor",
    "clock_factor",
]


def clock_key(k: int) -> int:
    """Key of the receiver clock bias (s) at keyframe ``k``."""
    return gtsam.symbol("c", k)


def drift_key(k: int) -> int:
    """Key of the receiver clock drift (s/s) at keyframe ``k``."""
    return gtsam.symbol("d", k)


@dataclass(frozen=True, eq=False)
class Anchor:
    """Where a measurement sits in the graph.

    Attributes
    ----------
    k : int
        Keyframe index (at or before the measurement time).
    tau : float
        ``t_m − t_k``, s (≥ 0; 0 at the keyframe).
    pim : gtsam.PreintegratedImuMeasurements or None
        IMU preintegration from ``t_k`` to ``t_m``; None at the keyframe.
    """

    k: int
    tau: float = 0.0
    pim: object = None

    @property
    def at_keyframe(self) -> bool:
        return self.pim is None


# ------------------------------------------------------------------------------- noise models


def gaussian(cov) -> object:
    """``gtsam.noiseModel.Gaussian`` of a full covariance, never "simplified".

    GTSAM's default (``smart=True``) turns a covariance whose off-diagonal entries are below an
    *absolute* 1e-9 into a diagonal model: harmless in metres, it silently drops the correlations
    of covariances in rad² (LOS: ~1e-7) or s² (clock: ~1e-20). So it is always off here.
    """
    cov = np.atleast_2d(np.asarray(cov, dtype=float))
    if cov.shape[0] != cov.shape[1] or not np.all(np.isfinite(cov)):
        raise ValueError(f"cov: expected a finite square matrix, got shape {cov.shape}")
    return gtsam.noiseModel.Gaussian.Covariance(0.5 * (cov + cov.T), False)


def noise_model(cov, robust: str = "huber", prob: float = 0.99):
    """Gaussian noise of covariance ``cov``, optionally inside a robust kernel.

    Parameters
    ----------
    cov : array_like, shape (m, m)
        Measurement covariance (SPD).
    robust : {"huber", "cauchy", "none"}
        Kernel on the whitened residual norm.
    prob : float
        The kernel's threshold is ``√chi2.ppf(prob, m)``.

    Returns
    -------
    gtsam.noiseModel.Base
    """
    base = gaussian(cov)
    cov = np.atleast_2d(np.asarray(cov, dtype=float))
    if robust == "none":
        return base
    if not 0.0 < prob < 1.0:
        raise ValueError(f"prob: must be in (0, 1), got {prob!r}")
    k = math.sqrt(float(chi2.ppf(prob, cov.shape[0])))
    if robust == "huber":
        est = gtsam.noiseModel.mEstimator.Huber.Create(k)
    elif robust == "cauchy":
        est = gtsam.noiseModel.mEstimator.Cauchy.Create(k)
    else:
        raise ValueError(f"robust: expected 'huber', 'cauchy' or 'none', got {robust!r}")
    return gtsam.noiseModel.Robust.Create(est, base)


def offset_covariance(J9: np.ndarray, anchor: Anchor) -> np.ndarray:
    """Measurement-space covariance of the IMU prediction from the keyframe to the measurement.

    ``J9 G Σ Gᵀ J9ᵀ`` with ``Σ = pim.preintMeasCov()`` (tangent ``[δφ, δp, δv]`` of the
    preintegrated delta: rotation in the body axes at ``t_m``, position and velocity in those at
    ``t_k``) and ``G = diag(I, ΔRᵀ, ΔRᵀ)`` into the state tangent at ``t_m``. Zero at a keyframe.
    """
    m = J9.shape[0]
    if anchor.pim is None:
        return np.zeros((m, m))
    S = np.asarray(anchor.pim.preintMeasCov())
    dRt = anchor.pim.deltaRij().matrix().T
    G = np.eye(9)
    G[3:6, 3:6] = dRt
    G[6:9, 6:9] = dRt
    JG = J9 @ G
    return JG @ S @ JG.T


# --------------------------------------------------------------------------- residual functions


_I3 = np.eye(3)


def _unit_and_projector(w: np.ndarray):
    L = math.sqrt(float(w @ w))
    if L < 1e-6:
        raise ValueError("rho: camera and target coincide, LOS undefined")
    u = w / L
    return u, (_I3 - u[:, None] * u[None, :]) / L


def chief_los_residual(R, meas):
    """Chief camera LOS to a deputy against the differential-GNSS baseline.

    ``w = C_cb (Rᵀ ρ − r)`` (``ρ = meas.rho_n`` from the chief's antenna, ``r`` the camera's
    offset from it in body axes), ``û = w/|w|``, ``e = Bᵀ (û − u)`` with ``B`` the tangent basis
    of the measured LOS ``u``. The right perturbation moves only ``Rᵀρ`` (``r`` is body-fixed):
    ``∂e/∂ω = Bᵀ (I − ûûᵀ)/|w| C_cb [Rᵀρ×]``; no position dependence (the baseline is measured).

    Parameters
    ----------
    R : ndarray, shape (3, 3)
        ``C_nb`` at the exposure.
    meas : filters.measurements.LosMeasurement

    Returns
    -------
    e : ndarray, shape (2,)
        rad-like tangent-plane error.
    J9 : ndarray, shape (2, 9)
    """
    C_cb = meas.C_bc.T
    q = R.T @ meas.rho_n
    u_hat, Pj = _unit_and_projector(C_cb @ (q - meas.lever_arm_b))
    Bt = tangent_basis(meas.los_c).T
    e = Bt @ (u_hat - meas.los_c)
    J9 = np.zeros((2, 9))
    J9[:, 0:3] = Bt @ Pj @ C_cb @ skew(q)
    return e, J9


def chief_los_covariance(R, meas) -> np.ndarray:
    """2×2 covariance of :func:`chief_los_residual`: ``R_los + J_ρ R_ρ J_ρᵀ``, ``J_ρ = ∂e/∂ρ``
    at the attitude ``R`` (the EKF's ``R`` of :func:`filters.models.los.chief_los`)."""
    C_cb = meas.C_bc.T
    _, Pj = _unit_and_projector(C_cb @ (R.T @ meas.rho_n - meas.lever_arm_b))
    J = tangent_basis(meas.los_c).T @ Pj @ C_cb @ R.T
    return np.asarray(meas.R_los) + J @ meas.R_rho @ J.T


def father_los_residual(R, p, meas):
    """Son camera LOS to the father against the father's broadcast position.

    ``w = C_cb (Rᵀ (p_f − p) − r)``; ``∂e/∂ω = Bᵀ(I − ûûᵀ)/|w| C_cb [Rᵀ(p_f − p)×]`` and, with
    ``p ← p + R δp_b``, ``∂e/∂δp_b = −Bᵀ(I − ûûᵀ)/|w| C_cb``: the position is observable.

    Parameters
    ----------
    R : ndarray, shape (3, 3)
    p : ndarray, shape (3,)
        Son's body position, NED, m.
    meas : filters.measurements.LosToFather

    Returns
    -------
    e : ndarray, shape (2,)
    J9 : ndarray, shape (2, 9)
    """
    C_cb = meas.C_bc.T
    q = R.T @ (meas.p_father_n - p)
    u_hat, Pj = _unit_and_projector(C_cb @ (q - meas.lever_arm_b))
    Bt = tangent_basis(meas.los_c).T
    e = Bt @ (u_hat - meas.los_c)
    A = Bt @ Pj @ C_cb
    J9 = np.zeros((2, 9))
    J9[:, 0:3] = A @ skew(q)
    J9[:, 3:6] = -A
    return e, J9


def father_los_covariance(R, p, meas) -> np.ndarray:
    """2×2 covariance of :func:`father_los_residual` with the father's broadcast covariance."""
    C_cb = meas.C_bc.T
    _, Pj = _unit_and_projector(C_cb @ (R.T @ (meas.p_father_n - p) - meas.lever_arm_b))
    J = tangent_basis(meas.los_c).T @ Pj @ C_cb @ R.T
    return np.asarray(meas.R_los) + J @ meas.R_father @ J.T


def mag_residual(R, meas):
    """Heading ``ψ = atan2(C_10, C_00)``: ``e = wrap(ψ − ψ_meas)``.

    With ``δθ_n = R ω``: ``∂ψ/∂ω = [−C_00 C_20, −C_10 C_20, C_00² + C_10²] R / (C_00² + C_10²)``
    (the row of :func:`filters.models.mag.heading`).

    Returns
    -------
    e : ndarray, shape (1,)
        rad.
    J9 : ndarray, shape (1, 9)
    """
    c00, c10, c20 = float(R[0, 0]), float(R[1, 0]), float(R[2, 0])
    den = c00 * c00 + c10 * c10
    if den < 1e-6:
        raise ValueError("R: heading undefined at pitch ±90°")
    e = np.array([wrap_angle(math.atan2(c10, c00) - meas.yaw)])
    J9 = np.zeros((1, 9))
    J9[0, 0:3] = np.array([-c00 * c20, -c10 * c20, den]) @ R / den
    return e, J9


def baro_residual(R, p, meas):
    """Barometric altitude ``h = −p_D + offset``: ``e = h − h_meas``, ``∂e/∂δp_b = −R[2, :]``.

    Returns
    -------
    e : ndarray, shape (1,)
        m.
    J9 : ndarray, shape (1, 9)
    """
    e = np.array([-float(p[2]) + meas.offset - meas.h])
    J9 = np.zeros((1, 9))
    J9[0, 3:6] = -R[2, :]
    return e, J9


def gnss_position_residual(R, p, meas):
    """Antenna position ``p + R r``: ``e = p + R r − z``, ``∂e/∂ω = −R[r×]``, ``∂e/∂δp_b = R``.

    Returns
    -------
    e : ndarray, shape (3,)
    J9 : ndarray, shape (3, 9)
    """
    r = meas.lever_arm_b
    e = p + R @ r - meas.p_n
    J9 = np.zeros((3, 9))
    J9[:, 0:3] = -R @ skew(r)
    J9[:, 3:6] = R
    return e, J9


def gnss_velocity_residual(R, v, b_g, w_ib_b, w_ie_n, meas):
    """Antenna velocity ``v + R (w_nb × r)``, ``w_nb = w_ib − b_g − Rᵀ w_ie``.

    ``∂e/∂ω = −R[(w_nb × r)×] + R[r×][Rᵀw_ie×]``, ``∂e/∂δv_b = R``, ``∂e/∂b_g = R[r×]``.

    Parameters
    ----------
    R : ndarray, shape (3, 3)
    v : ndarray, shape (3,)
    b_g : ndarray, shape (3,)
        Gyro bias, rad/s.
    w_ib_b : ndarray, shape (3,)
        Raw gyro at the measurement time, rad/s.
    w_ie_n : ndarray, shape (3,)
        Earth rate, rad/s.
    meas : filters.measurements.GnssVelocity

    Returns
    -------
    e : ndarray, shape (3,)
    J9 : ndarray, shape (3, 9)
    J_bg : ndarray, shape (3, 3)
    """
    r = meas.lever_arm_b
    we_b = R.T @ w_ie_n
    u = _cross(w_ib_b - b_g - we_b, r)
    e = v + R @ u - meas.v_n
    Rr = R @ skew(r)
    J9 = np.zeros((3, 9))
    J9[:, 0:3] = -R @ skew(u) + Rr @ skew(we_b)
    J9[:, 6:9] = R
    return e, J9, Rr


def pseudorange_residual(R, p, clock_s, meas, C_en, p_e0):
    """Code pseudorange (the model of :func:`filters.models.pseudorange.pseudorange`).

    ``ρ̂ = |s − p_rx| + (Ω/c)(s_x y_rx − s_y x_rx) + c δt − sat_clock + iono + tropo`` with
    ``p_rx = p_e0 + C_en (p + R r)``; ``g = ∂ρ̂/∂p_rx``, ``∂e/∂ω = −g C_en R[r×]``,
    ``∂e/∂δp_b = g C_en R``, ``∂e/∂δt = c``.

    Parameters
    ----------
    R : ndarray, shape (3, 3)
    p : ndarray, shape (3,)
    clock_s : float
        Receiver clock bias, s.
    meas : filters.measurements.Pseudorange
    C_en : ndarray, shape (3, 3)
    p_e0 : ndarray, shape (3,)

    Returns
    -------
    e : ndarray, shape (1,)
        m.
    J9 : ndarray, shape (1, 9)
    J_clk : float
        ``∂e/∂δt`` = c, m/s.
    """
    r = meas.lever_arm_b
    Rr = R @ r
    p_rx = p_e0 + C_en @ (p + Rr)
    s = meas.sat_p_e
    d = s - p_rx
    rng = math.sqrt(float(d @ d))
    k = OMEGA_IE / C_LIGHT
    rho = (rng + k * (s[0] * p_rx[1] - s[1] * p_rx[0]) + C_LIGHT * clock_s - meas.sat_clock_m
           + meas.iono_m + meas.tropo_m)
    g = -d / rng + k * np.array([-s[1], s[0], 0.0])
    gCR = (g @ C_en) @ R
    J9 = np.zeros((1, 9))
    J9[0, 0:3] = -gCR @ skew(r)
    J9[0, 3:6] = gCR
    return np.array([rho - meas.rho_m]), J9, C_LIGHT


class _RateState(NamedTuple):
    """The nominal-state fields :func:`filters.models.doppler.pseudorange_rate` reads."""

    C_nb: np.ndarray
    p_n: np.ndarray
    v_n: np.ndarray
    clock_drift_mps: float


_RATE_LAYOUT = StateLayout.with_clock()
_NO_EARTH_RATE = np.zeros(3)  # the Doppler model does not read ModelContext.w_ie_n


def pseudorange_rate_residual(R, p, v, drift, meas, ecef, w_ib_b):
    """Pseudorange rate (Doppler): the EKF's model :func:`filters.models.doppler.pseudorange_rate`
    itself (prediction and Jacobian), on the graph's tangent (``∂e/∂ω_b = H_θ R`` …) and with
    the clock drift in s/s.

    Parameters
    ----------
    R : ndarray, shape (3, 3)
    p, v : ndarray, shape (3,)
    drift : float
        Receiver clock drift, s/s.
    meas : filters.models.doppler.PseudorangeRate
    ecef : filters.models.pseudorange.EcefOrigin
    w_ib_b : ndarray, shape (3,)
        Raw gyro at the measurement time, rad/s (the antenna's lever-arm velocity; the model
        neglects the gyro bias there, 2e-4 m/s).

    Returns
    -------
    e : ndarray, shape (1,)
        m/s.
    J9 : ndarray, shape (1, 9)
    J_drift : float
        ``∂e/∂drift`` = c, m/s.
    """
    st = _RateState(np.asarray(R, dtype=float), np.asarray(p, dtype=float), np.asarray(v, dtype=float),
                    C_LIGHT * float(drift))
    lin = pseudorange_rate(st, meas, _RATE_LAYOUT, ModelContext(np.asarray(w_ib_b, dtype=float), _NO_EARTH_RATE, ecef))
    H = lin.H[:, :9]  # δp_n, δv_n, δθ_n
    J9 = np.zeros((1, 9))
    J9[:, 0:3] = H[:, _RATE_LAYOUT.att] @ R
    J9[:, 3:6] = H[:, _RATE_LAYOUT.p] @ R
    J9[:, 6:9] = H[:, _RATE_LAYOUT.v] @ R
    return -lin.y, J9, C_LIGHT


# ----------------------------------------------------------------------------------- factors


@dataclass(frozen=True, eq=False)
class MeasurementFactor:
    """A measurement factor with its bookkeeping.

    Attributes
    ----------
    factor : gtsam.NonlinearFactor
    kind : str
        The EKF's kind (``los``, ``los_father``, ``gnss_pos``, ``gnss_vel``, ``mag``, ``baro``,
        ``pr``), for the used/rejected counts.
    tag : str
        Deputy / satellite (as the EKF's ``tag``).
    k : int
        Keyframe.
    cov : ndarray, shape (m, m)
        Its Gaussian covariance (before the robust kernel), for the χ² gate of the counts.
    t : float
        Measurement time, s.
    """

    factor: object
    kind: str
    tag: str
    k: int
    cov: np.ndarray
    t: float

    @property
    def dof(self) -> int:
        return self.cov.shape[0]


def _nav_keys(k: int):
    return X(k), VEL(k), B(k)


def _custom(noise, anchor: Anchor, residual, *, use_v: bool = False, use_b: bool = False,
            clock: bool = False, drift: bool = False):
    """CustomFactor around ``residual(R, p, v, b, c) -> (e, J9, J_b(…, 6) | None,
    J_c(…, 1) | None)`` evaluated at the measurement time (see the module docstring). ``c`` is
    the clock bias at the measurement time (s) with ``clock``, the clock drift (s/s) with
    ``drift`` (constant between keyframes in the clock model), else 0."""
    if clock and drift:
        raise ValueError("_custom: a residual takes the clock bias or the drift, not both")
    kx, kv, kb = _nav_keys(anchor.k)
    kc, kd = clock_key(anchor.k), drift_key(anchor.k)
    kcd = kc if clock else kd
    if anchor.pim is None:
        keys = [kx] + ([kv] if use_v else []) + ([kb] if use_b else []) + ([kcd] if clock or drift else [])

        def error(this, values, H):
            pose = values.atPose3(kx)
            R = pose.rotation().matrix()
            v = values.atVector(kv) if use_v else None
            b = values.atConstantBias(kb).vector() if use_b else None
            c = values.atDouble(kcd) if clock or drift else 0.0
            e, J9, Jb, Jc = residual(R, pose.translation(), v, b, c)
            if H is not None:
                H[0] = J9[:, 0:6]
                i = 1
                if use_v:
                    H[i] = J9[:, 6:9] @ R.T
                    i += 1
                if use_b:
                    H[i] = Jb
                    i += 1
                if clock or drift:
                    H[i] = Jc
            return e

        return gtsam.CustomFactor(noise, keys, error)

    pim, tau = anchor.pim, float(anchor.tau)
    keys = [kx, kv, kb] + ([kc, kd] if clock else []) + ([kd] if drift else [])

    def error_offset(this, values, H):
        pose = values.atPose3(kx)
        v_k = values.atVector(kv)
        bias = values.atConstantBias(kb)
        if clock:
            c = values.atDouble(kc) + tau * values.atDouble(kd)
        else:
            c = values.atDouble(kd) if drift else 0.0
        rot = pose.rotation()
        H1 = np.zeros((9, 9), order="F")
        H2 = np.zeros((9, 6), order="F")
        nav = pim.predict(gtsam.NavState(rot, pose.translation(), v_k), bias, H1, H2)
        e, J9, Jb, Jc = residual(nav.attitude().matrix(), nav.position(), nav.velocity(), bias.vector(), c)
        if H is not None:
            Js = J9 @ H1
            H[0] = Js[:, 0:6]
            H[1] = Js[:, 6:9] @ rot.matrix().T
            Jbias = J9 @ H2
            H[2] = Jbias if Jb is None else Jbias + Jb
            if clock:
                H[3] = Jc
                H[4] = Jc * tau
            if drift:
                H[3] = Jc
        return e

    return gtsam.CustomFactor(noise, keys, error_offset)


def _kf_state(values_or_state, anchor: Anchor):
    """(R, p) at the measurement time from an estimate ``(R_k, p_k, v_k, bias_k)`` (for the
    noise computed at factor creation)."""
    R, p, v, bias = values_or_state
    if anchor.pim is None:
        return R, p
    nav = anchor.pim.predict(gtsam.NavState(gtsam.Rot3(R), p, v), bias)
    return nav.attitude().matrix(), nav.position()


def _finish(kind, tag, anchor, meas, cov, J9_at_est, residual, robust, prob, **flags):
    cov = np.asarray(cov, dtype=float) + offset_covariance(J9_at_est, anchor)
    f = _custom(noise_model(cov, robust, prob), anchor, residual, **flags)
    return MeasurementFactor(f, kind, tag, anchor.k, cov, float(meas.t))


def chief_los_factor(meas, anchor: Anchor, estimate, robust: str = "huber", prob: float = 0.99):
    """Factor of a :class:`~filters.measurements.LosMeasurement` (keys ``X(k)`` [, ``V, B``]).

    Parameters
    ----------
    meas : filters.measurements.LosMeasurement
    anchor : Anchor
    estimate : tuple
        ``(C_nb (3, 3), p_n (3,), v_n (3,), gtsam.imuBias.ConstantBias)`` of keyframe ``k``:
        the linearisation point of the noise (baseline covariance through the geometry).
    robust, prob : see :func:`noise_model`

    Returns
    -------
    MeasurementFactor
    """
    R, _ = _kf_state(estimate, anchor)
    _, J9 = chief_los_residual(R, meas)

    def res(R, p, v, b, c):
        e, J = chief_los_residual(R, meas)
        return e, J, None, None

    return _finish("los", meas.source, anchor, meas, chief_los_covariance(R, meas), J9, res, robust, prob)


def father_los_factor(meas, anchor: Anchor, estimate, robust: str = "huber", prob: float = 0.99):
    """Factor of a :class:`~filters.measurements.LosToFather` (keys ``X(k)`` [, ``V, B``]);
    arguments as :func:`chief_los_factor`."""
    R, p = _kf_state(estimate, anchor)
    _, J9 = father_los_residual(R, p, meas)

    def res(R, p, v, b, c):
        e, J = father_los_residual(R, p, meas)
        return e, J, None, None

    return _finish("los_father", meas.source, anchor, meas, father_los_covariance(R, p, meas), J9, res,
                   robust, prob)


def mag_factor(meas, anchor: Anchor, estimate, robust: str = "huber", prob: float = 0.99):
    """Factor of a :class:`~filters.measurements.MagHeading`; arguments as
    :func:`chief_los_factor`."""
    R, _ = _kf_state(estimate, anchor)
    _, J9 = mag_residual(R, meas)

    def res(R, p, v, b, c):
        e, J = mag_residual(R, meas)
        return e, J, None, None

    return _finish("mag", "", anchor, meas, np.array([[meas.sigma**2]]), J9, res, robust, prob)


def baro_factor(meas, anchor: Anchor, estimate, robust: str = "huber", prob: float = 0.99):
    """Factor of a :class:`~filters.measurements.BaroAltitude`; arguments as
    :func:`chief_los_factor`."""
    R, p = _kf_state(estimate, anchor)
    _, J9 = baro_residual(R, p, meas)

    def res(R, p, v, b, c):
        e, J = baro_residual(R, p, meas)
        return e, J, None, None

    return _finish("baro", "", anchor, meas, np.array([[meas.sigma**2]]), J9, res, robust, prob)


def gnss_position_factor(meas, anchor: Anchor, estimate, robust: str = "huber", prob: float = 0.99):
    """Factor of a :class:`~filters.measurements.GnssPosition`.

    At a keyframe this is GTSAM's ``GPSFactorArm`` (C++: ``t + R r − z``, the same model);
    between keyframes a CustomFactor through the IMU prediction. Arguments as
    :func:`chief_los_factor`.
    """
    R, p = _kf_state(estimate, anchor)
    _, J9 = gnss_position_residual(R, p, meas)
    cov = np.asarray(meas.R, dtype=float) + offset_covariance(J9, anchor)
    noise = noise_model(cov, robust, prob)
    if anchor.pim is None:
        f = gtsam.GPSFactorArm(X(anchor.k), np.asarray(meas.p_n, dtype=float),
                               np.asarray(meas.lever_arm_b, dtype=float), noise)
    else:
        def res(R, p, v, b, c):
            e, J = gnss_position_residual(R, p, meas)
            return e, J, None, None

        f = _custom(noise, anchor, res)
    return MeasurementFactor(f, "gnss_pos", "", anchor.k, cov, float(meas.t))


def gnss_velocity_factor(meas, anchor: Anchor, estimate, w_ib_b, w_ie_n, robust: str = "huber",
                         prob: float = 0.99):
    """Factor of a :class:`~filters.measurements.GnssVelocity` (keys ``X, V, B``).

    Parameters
    ----------
    meas : filters.measurements.GnssVelocity
    anchor : Anchor
    estimate : tuple
        As :func:`chief_los_factor`.
    w_ib_b : array_like, shape (3,)
        Raw gyro sample at ``meas.t``, rad/s.
    w_ie_n : array_like, shape (3,)
        Earth rate, rad/s.
    robust, prob : see :func:`noise_model`

    Returns
    -------
    MeasurementFactor
    """
    w_ib_b = np.array(w_ib_b, dtype=float)
    w_ie_n = np.array(w_ie_n, dtype=float)
    Rk, pk, vk, bias = estimate
    R, _ = _kf_state(estimate, anchor)
    _, J9, _ = gnss_velocity_residual(R, vk, bias.gyroscope(), w_ib_b, w_ie_n, meas)

    def res(R, p, v, b, c):
        e, J, Jg = gnss_velocity_residual(R, v, b[3:6], w_ib_b, w_ie_n, meas)
        Jb = np.zeros((3, 6))
        Jb[:, 3:6] = Jg
        return e, J, Jb, None

    return _finish("gnss_vel", "", anchor, meas, np.asarray(meas.R), J9, res, robust, prob, use_v=True,
                   use_b=True)


def pseudorange_factor(meas, anchor: Anchor, estimate, C_en, p_e0, robust: str = "huber",
                       prob: float = 0.99):
    """Factor of a :class:`~filters.measurements.Pseudorange` with the clock keys.

    At a keyframe this is GTSAM's ``PseudorangeFactorArm`` (C++) with ``ecef_T_nav`` = the NED
    origin: its ``geodist`` is ``|s − p_rx| + (Ω/c)(s_x y_rx − s_y x_rx)`` — the Sagnac form and
    sign of :mod:`filters.models.pseudorange` (GTSAM's ``OMGE`` is the same IS-GPS-200 rate) —
    plus ``c (δt − δt_sv)``; the modelled iono/tropo delays are taken off the measured range and
    the satellite clock (m) divided by c. Between keyframes a CustomFactor of the same model on
    ``X, V, B, C, D`` with ``δt(t_m) = C + τ D``.

    Parameters
    ----------
    meas : filters.measurements.Pseudorange
    anchor : Anchor
    estimate : tuple
        As :func:`chief_los_factor`.
    C_en : array_like, shape (3, 3)
        NED → ECEF at the origin.
    p_e0 : array_like, shape (3,)
        ECEF origin, m.
    robust, prob : see :func:`noise_model`

    Returns
    -------
    MeasurementFactor
    """
    C_en = np.array(C_en, dtype=float)
    p_e0 = np.array(p_e0, dtype=float)
    cov = np.array([[meas.sigma_m**2]])
    if anchor.pim is None:
        noise = noise_model(cov, robust, prob)
        ecef_T_nav = gtsam.Pose3(gtsam.Rot3(C_en), p_e0)
        f = gtsam.PseudorangeFactorArm(
            X(anchor.k), clock_key(anchor.k), float(meas.rho_m - meas.iono_m - meas.tropo_m),
            np.asarray(meas.sat_p_e, dtype=float), np.asarray(meas.lever_arm_b, dtype=float), ecef_T_nav,
            float(meas.sat_clock_m / C_LIGHT), noise)
        return MeasurementFactor(f, "pr", meas.sv_id, anchor.k, cov, float(meas.t))
    R, p = _kf_state(estimate, anchor)
    _, J9, _ = pseudorange_residual(R, p, 0.0, meas, C_en, p_e0)

    def res(R, p, v, b, c):
        e, J, Jc = pseudorange_residual(R, p, c, meas, C_en, p_e0)
        return e, J, None, np.array([[Jc]])

    return _finish("pr", meas.sv_id, anchor, meas, cov, J9, res, robust, prob, clock=True)


def pseudorange_rate_factor(meas, anchor: Anchor, estimate, ecef, w_ib_b, robust: str = "huber",
                            prob: float = 0.99):
    """Factor of a :class:`~filters.models.doppler.PseudorangeRate` (keys ``X, V`` and the drift
    ``D`` at a keyframe; ``X, V, B, D`` between keyframes).

    Parameters
    ----------
    meas : filters.models.doppler.PseudorangeRate
    anchor : Anchor
    estimate : tuple
        As :func:`chief_los_factor`.
    ecef : filters.models.pseudorange.EcefOrigin
    w_ib_b : array_like, shape (3,)
        Raw gyro at the measurement time, rad/s.
    robust, prob : see :func:`noise_model`

    Returns
    -------
    MeasurementFactor
        Kind ``prr`` (the EKF's).
    """
    w = np.array(w_ib_b, dtype=float)
    cov = np.array([[meas.sigma_mps**2]])
    Rk, pk, vk, bias = estimate
    if anchor.pim is None:
        R, p, v = Rk, pk, vk
    else:
        nav = anchor.pim.predict(gtsam.NavState(gtsam.Rot3(Rk), pk, vk), bias)
        R, p, v = nav.attitude().matrix(), nav.position(), nav.velocity()
    _, J9, _ = pseudorange_rate_residual(R, p, v, 0.0, meas, ecef, w)

    def res(R, p, v, b, d):
        e, J, Jd = pseudorange_rate_residual(R, p, v, d, meas, ecef, w)
        return e, J, None, np.array([[Jd]])

    return _finish("prr", meas.sv_id, anchor, meas, cov, J9, res, robust, prob, use_v=True, drift=True)


def clock_factor(k0: int, k1: int, dt: float, q_bias_s2: float, q_drift_s2: float):
    """Receiver-clock dynamics between keyframes ``k0`` and ``k1`` (keys ``C, D`` of both).

    ``e = [C₁ − C₀ − dt D₀, D₁ − D₀]`` with the exact discrete noise of the two-state model of
    :func:`filters.errorstate.error_dynamics` (white frequency + random-walk frequency):
    ``Q = [[q_b dt + q_d dt³/3, q_d dt²/2], [q_d dt²/2, q_d dt]]`` (in s², s²/s …).

    Parameters
    ----------
    k0, k1 : int
    dt : float
        s (> 0).
    q_bias_s2, q_drift_s2 : float
        PSDs in seconds: ``ClockNoise.q_bias / c²`` (s²/s) and ``q_drift / c²`` (s²/s³).

    Returns
    -------
    gtsam.CustomFactor
    """
    if not (math.isfinite(dt) and dt > 0.0):
        raise ValueError(f"dt: must be > 0 s, got {dt!r}")
    Q = np.array([[q_bias_s2 * dt + q_drift_s2 * dt**3 / 3.0, q_drift_s2 * dt**2 / 2.0],
                  [q_drift_s2 * dt**2 / 2.0, q_drift_s2 * dt]])
    if np.linalg.det(Q) <= 0.0:
        raise ValueError("clock noise: q_bias and q_drift must both be > 0")
    keys = [clock_key(k0), drift_key(k0), clock_key(k1), drift_key(k1)]
    J = [np.array([[-1.0], [0.0]]), np.array([[-dt], [-1.0]]), np.array([[1.0], [0.0]]),
         np.array([[0.0], [1.0]])]

    def error(this, values, H):
        c0, d0, c1, d1 = (values.atDouble(key) for key in keys)
        if H is not None:
            for i in range(4):
                H[i] = J[i]
        return np.array([c1 - c0 - dt * d0, d1 - d0])

    return gtsam.CustomFactor(gaussian(Q), keys, error)
