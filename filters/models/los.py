"""Camera line-of-sight models, residual on the unit sphere.

The predicted LOS is ``û = w/|w|`` with ``w = C_cb C_bn ρ'`` (``C_cb = C_bcᵀ``; the paper's
``R_nb`` and ``R_bc`` are our ``C_bn`` and ``C_cb``), where ``ρ'`` goes from the camera centre
to the target in NED. The residual is ``y = Bᵀ (u − û)`` with ``B = tangent_basis(u)`` of the
*measured* LOS ``u`` (2-D, ≈ the angular error in rad), so ``H = Bᵀ ∂û/∂δx`` and
``∂û/∂w = (I − û ûᵀ)/|w|``.

With ``C_nb = exp(δθ) Ĉ_nb`` and a camera offset ``r`` (body axes) from a point ``o`` whose
vector to the target is ``ρ_o``: ``ρ' = ρ_o − C_nb r`` and, to first order,
``C_bn ρ' = Ĉ_bn (ρ̂' + [ρ_o×] δθ)``; the attitude Jacobian therefore uses ``ρ_o`` (not ``ρ'``).

- Chief/deputy (:func:`chief_los`): ``ρ_o = rho_n`` (DGPS/CDGPS baseline from the chief's
  antenna, measured): only the attitude block is non-zero, and the baseline's covariance enters
  the noise, ``R = R_los + J_ρ R_ρ J_ρᵀ``, ``J_ρ = Bᵀ ∂û/∂ρ``.
- Father/son (:func:`father_los`): ``ρ_o = p_father − p_n``: the position block
  ``Bᵀ ∂û/∂w (−C_cb C_bn)`` is what makes the son's position observable, and the father's
  broadcast covariance enters ``R`` the same way. With a Gauss–Markov block
  ``"father_bias"`` (3, NED, m) in the layout the broadcast is ``p_father + b_f`` (its
  near-constant GNSS error is a state, not noise): ``ρ_o = p_father − b̂_f − p_n``, the block's
  Jacobian equals the position's, and ``R_father`` should then hold only the fast part of the
  broadcast error. The LOS observes ``p_n − b_f`` (the relative position) and, through the
  father's motion over time, the attitude.

Other neglected effects, bounded: the offset between the other vehicle's antenna and its visual
centre (~0.1 m, unknown attitude: 1 mrad at 100 m, to be covered by ``R_los``) and the
time skew between camera exposure and baseline epoch (the caller interpolates).
"""

from __future__ import annotations

import numpy as np

from filters.measurements import tangent_basis
from filters.models import Linearization, ModelContext
from filters.so3 import skew

__all__ = ["chief_los", "father_los", "los_prediction", "FATHER_BIAS"]

#: name of the optional Gauss–Markov block of the father's broadcast position error (NED, m)
FATHER_BIAS = "father_bias"


def los_prediction(C_nb: np.ndarray, C_bc: np.ndarray, rho_cam_n: np.ndarray):
    """Predicted unit LOS in the camera frame and its derivative w.r.t. ``rho_cam_n``.

    Parameters
    ----------
    C_nb : ndarray, shape (3, 3)
        Attitude, body→NED.
    C_bc : ndarray, shape (3, 3)
        Camera mount, camera→body.
    rho_cam_n : ndarray, shape (3,)
        Camera centre → target, NED, m.

    Returns
    -------
    u_c : ndarray, shape (3,)
        Unit LOS in the camera frame.
    J : ndarray, shape (3, 3)
        ``∂u_c/∂rho_cam_n``.
    """
    C_cn = C_bc.T @ C_nb.T
    w = C_cn @ rho_cam_n
    L = float(np.linalg.norm(w))
    if L < 1e-6:
        raise ValueError("rho_cam_n: camera and target coincide, LOS undefined")
    u = w / L
    J = (np.eye(3) - np.outer(u, u)) / L @ C_cn
    return u, J


def chief_los(state, meas, layout, ctx: ModelContext) -> Linearization:
    """Chief camera LOS to a deputy against the differential-GNSS baseline.

    Parameters
    ----------
    state : filters.ins.NavState
        Chief's nominal state.
    meas : filters.measurements.LosMeasurement
    layout : filters.errorstate.StateLayout
    ctx : ModelContext
        Unused.

    Returns
    -------
    Linearization
        ``y`` (2,) rad-like tangent residual; ``H`` (2, n) on δθ; ``R`` (2, 2).
    """
    C = state.C_nb
    rho_cam = meas.rho_n - C @ meas.lever_arm_b
    u_hat, J = los_prediction(C, meas.C_bc, rho_cam)
    B = tangent_basis(meas.los_c)
    Bt = B.T
    y = Bt @ (meas.los_c - u_hat)
    J_rho = Bt @ J  # (2, 3): ∂(Bᵀû)/∂ρ
    H = np.zeros((2, layout.dim))
    H[:, layout.att] = J_rho @ skew(meas.rho_n)
    R = meas.R_los + J_rho @ meas.R_rho @ J_rho.T
    return Linearization(y, H, R, "los", meas.source)


def father_los(state, meas, layout, ctx: ModelContext) -> Linearization:
    """Son camera LOS to the father against the father's broadcast position.

    Parameters
    ----------
    state : filters.ins.NavState
        Son's nominal state.
    meas : filters.measurements.LosToFather
    layout : filters.errorstate.StateLayout
    ctx : ModelContext
        ``blocks["father_bias"]`` when the layout has that block.

    Returns
    -------
    Linearization
        ``y`` (2,); ``H`` (2, n) on δp, δθ (and δb_f); ``R`` (2, 2) with the father's covariance.
    """
    C = state.C_nb
    has_bias = layout.has_block(FATHER_BIAS)
    rho_o = meas.p_father_n - state.p_n
    if has_bias:
        rho_o = rho_o - ctx.blocks[FATHER_BIAS]
    rho_cam = rho_o - C @ meas.lever_arm_b
    u_hat, J = los_prediction(C, meas.C_bc, rho_cam)
    Bt = tangent_basis(meas.los_c).T
    y = Bt @ (meas.los_c - u_hat)
    J_rho = Bt @ J
    H = np.zeros((2, layout.dim))
    H[:, layout.p] = -J_rho
    H[:, layout.att] = J_rho @ skew(rho_o)
    if has_bias:
        H[:, layout.block(FATHER_BIAS)] = -J_rho
    R = meas.R_los + J_rho @ meas.R_father @ J_rho.T
    return Linearization(y, H, R, "los_father", meas.source)
