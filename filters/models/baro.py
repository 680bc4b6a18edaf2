"""Barometric altitude: ``h = −p_d + offset`` (the barometer's lever arm is neglected: a few cm
against metre-level barometer noise)."""

from __future__ import annotations

import numpy as np

from filters.models import Linearization, ModelContext

__all__ = ["altitude"]


def altitude(state, meas, layout, ctx: ModelContext) -> Linearization:
    """Barometric altitude.

    Parameters
    ----------
    state : filters.ins.NavState
    meas : filters.measurements.BaroAltitude
    layout : filters.errorstate.StateLayout
    ctx : ModelContext
        Unused.

    Returns
    -------
    Linearization
        ``y`` (1,) m; ``H`` (1, n) = −1 on δp_d; ``R`` = σ².
    """
    y = np.array([meas.h - (-float(state.p_n[2]) + meas.offset)])
    H = np.zeros((1, layout.dim))
    H[0, layout.p.start + 2] = -1.0
    return Linearization(y, H, np.array([[meas.sigma**2]]), "baro")
