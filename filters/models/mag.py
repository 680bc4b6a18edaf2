"""Magnetometer heading: the yaw of ``C_nb``, ``ψ = atan2(C_10, C_00)``.

With a Gauss–Markov block ``"mag_bias"`` (1 state, rad) in the layout the slowly varying
disturbance of the magnetic heading (nearby structures, motor currents) is a state:
``ψ_mag = ψ + b_mag``, Jacobian 1, and ``R`` should then hold only the fast noise.
"""

from __future__ import annotations

import math

import numpy as np

from filters.models import Linearization, ModelContext

__all__ = ["heading", "wrap_angle", "MAG_BIAS"]

#: name of the optional Gauss–Markov block of the magnetic heading disturbance (rad)
MAG_BIAS = "mag_bias"


def wrap_angle(a: float) -> float:
    """Wrap an angle to ``(-π, π]``, rad."""
    w = math.remainder(a, 2.0 * math.pi)
    return math.pi if w == -math.pi else w


def heading(state, meas, layout, ctx: ModelContext) -> Linearization:
    """True heading (yaw) measurement.

    With ``C = exp(δθ) Ĉ``: ``dC_10 = δθ_z C_00 − δθ_x C_20`` and
    ``dC_00 = δθ_y C_20 − δθ_z C_10``, hence
    ``dψ = (−C_00 C_20 δθ_x − C_10 C_20 δθ_y + (C_00² + C_10²) δθ_z) / (C_00² + C_10²)``.

    Parameters
    ----------
    state : filters.ins.NavState
    meas : filters.measurements.MagHeading
    layout : filters.errorstate.StateLayout
    ctx : ModelContext
        ``blocks["mag_bias"]`` when the layout has that block.

    Returns
    -------
    Linearization
        ``y`` (1,) rad, wrapped to ``(-π, π]``; ``H`` (1, n) on δθ (and δb_mag); ``R`` = σ².

    Raises
    ------
    ValueError
        If the pitch is within ~0.06° of ±90° (heading undefined).
    """
    C = state.C_nb
    c00, c10, c20 = float(C[0, 0]), float(C[1, 0]), float(C[2, 0])
    den = c00 * c00 + c10 * c10
    if den < 1e-6:
        raise ValueError("state: heading undefined at pitch ±90°")
    yaw = math.atan2(c10, c00)
    has_bias = layout.has_block(MAG_BIAS)
    b = float(ctx.blocks[MAG_BIAS][0]) if has_bias else 0.0
    y = np.array([wrap_angle(meas.yaw - yaw - b)])
    H = np.zeros((1, layout.dim))
    H[0, layout.att] = np.array([-c00 * c20, -c10 * c20, den]) / den
    if has_bias:
        H[0, layout.block(MAG_BIAS)] = 1.0
    return Linearization(y, H, np.array([[meas.sigma**2]]), "mag")
