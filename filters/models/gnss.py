"""GNSS position and velocity of an antenna offset from the IMU (loosely coupled).

``p_ant = p_n + C_nb r_b`` and ``v_ant = v_n + C_nb (w_nb_b × r_b)`` with
``w_nb_b = w_ib_b − b_g − C_bn w_ie_n`` (``n`` is earth-fixed, so this is the rate relative to
the earth). ``r_b`` is the measurement's ``lever_arm_b``.
"""

from __future__ import annotations

import numpy as np

from filters.models import Linearization, ModelContext
from filters.so3 import skew

__all__ = ["position", "velocity"]


def position(state, meas, layout, ctx: ModelContext) -> Linearization:
    """Antenna position.

    Parameters
    ----------
    state : filters.ins.NavState
    meas : filters.measurements.GnssPosition
    layout : filters.errorstate.StateLayout
    ctx : ModelContext
        Unused.

    Returns
    -------
    Linearization
        ``y`` (3,) m, ``H`` (3, n) with blocks on δp (I) and δθ (−[C_nb r×]), ``R`` = meas.R.
    """
    Cr = state.C_nb @ meas.lever_arm_b
    y = meas.p_n - (state.p_n + Cr)
    H = np.zeros((3, layout.dim))
    H[:, layout.p] = np.eye(3)
    H[:, layout.att] = -skew(Cr)
    return Linearization(y, H, np.array(meas.R), "gnss_pos")


def velocity(state, meas, layout, ctx: ModelContext) -> Linearization:
    """Antenna velocity relative to the earth.

    Parameters
    ----------
    state : filters.ins.NavState
    meas : filters.measurements.GnssVelocity
    layout : filters.errorstate.StateLayout
    ctx : ModelContext
        ``w_ib_b`` (raw gyro sample at ``meas.t``) and ``w_ie_n``.

    Returns
    -------
    Linearization
        ``y`` (3,) m/s; ``H`` blocks on δv (I), δθ and δb_g (through the lever-arm term).
    """
    C = state.C_nb
    r = meas.lever_arm_b
    w_ie_n = np.asarray(ctx.w_ie_n, dtype=float)
    w_nb_b = np.asarray(ctx.w_ib_b, dtype=float) - state.b_g - C.T @ w_ie_n
    Cu = C @ np.cross(w_nb_b, r)
    y = meas.v_n - (state.v_n + Cu)
    H = np.zeros((3, layout.dim))
    H[:, layout.v] = np.eye(3)
    # δθ rotates the lever-arm velocity and changes the earth-rate part of w_nb_b
    H[:, layout.att] = -skew(Cu) + skew(C @ r) @ skew(w_ie_n)
    # a larger gyro bias means a smaller w_nb_b: ∂(C (w × r))/∂b_g = C [r×]
    H[:, layout.bg] = C @ skew(r)
    return Linearization(y, H, np.array(meas.R), "gnss_vel")
