"""Barometric altitude: ``h = −p_d + offset`` (the barometer's lever arm is neglected: a few cm
against metre-level barometer noise). With a Gauss–Markov block ``"baro_bias"`` (1 state, m) in the
layout the barometer's slowly drifting offset is a state: ``h = −p_d + offset + b_baro``."""

from __future__ import annotations

import numpy as np

from filters.models import Linearization, ModelContext

__all__ = ["altitude", "BARO_BIAS"]

#: name of the optional Gauss–Markov block of the barometer's offset (m)
BARO_BIAS = "baro_bias"


def altitude(state, meas, layout, ctx: ModelContext) -> Linearization:
    """Barometric altitude.

    Parameters
    ----------
    state : filters.ins.NavState
    meas : filters.measurements.BaroAltitude
    layout : filters.errorstate.StateLayout
    ctx : ModelContext
        ``blocks["baro_bias"]`` when the layout has that block.

    Returns
    -------
    Linearization
        ``y`` (1,) m; ``H`` (1, n) = −1 on δp_d (+1 on δb_baro); ``R`` = σ².
    """
    y = np.array([meas.h - (-float(state.p_n[2]) + meas.offset)])
    H = np.zeros((1, layout.dim))
    H[0, layout.p.start + 2] = -1.0
    if layout.has_block(BARO_BIAS):
        y[0] -= float(ctx.blocks[BARO_BIAS][0])
        H[0, layout.block(BARO_BIAS)] = 1.0
    return Linearization(y, H, np.array([[meas.sigma**2]]), "baro")
