"""Measurement models of the error-state filters: pure functions with analytic Jacobians.

Every model has the signature ``model(state, meas, layout, ctx) -> Linearization`` where

- ``state`` is the nominal :class:`filters.ins.NavState` at the measurement time,
- ``meas`` the measurement (a frozen dataclass of :mod:`filters.measurements`),
- ``layout`` the :class:`filters.errorstate.StateLayout` that says where each error block sits,
- ``ctx`` a :class:`ModelContext` with what the state alone does not hold (the raw gyro
  sample at the measurement time, the earth rate, the ECEF origin of ``n``).

It returns the residual ``y = z ⊖ h(x̂)`` (angles wrapped, unit vectors in a 2-D tangent
plane), its Jacobian ``H = ∂h(x̂ ⊕ δx)/∂δx`` at ``δx = 0`` (so ``y ≈ H δx + v``), and the
noise covariance ``R`` of ``v``. ``x̂ ⊕ δx`` is the retraction of
:func:`filters.errorstate.inject` (``C_nb = exp(δθ) Ĉ_nb``, everything else additive).
Models never mutate their inputs.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

__all__ = ["Linearization", "ModelContext", "default_models"]


class Linearization(NamedTuple):
    """Output of a measurement model.

    Attributes
    ----------
    y : ndarray, shape (m,)
        Residual ``z ⊖ h(x̂)`` in the measurement's own units.
    H : ndarray, shape (m, n)
        Jacobian of the prediction with respect to the error state.
    R : ndarray, shape (m, m)
        Noise covariance of the residual (includes the uncertainty of any "known" inputs such
        as the other vehicle's position).
    kind : str
        Measurement family for counters and gating logs (``gnss_pos``, ``los`` …).
    tag : str
        Finer source (deputy name, satellite id); empty when there is none.
    gated : bool
        Whether the χ² gate applies (False for a pseudo-measurement built from the prior,
        :func:`filters.models.shadow.shadow_match`, whose robustness is in its likelihood).
        A linearisation with 0 rows means "nothing to apply" (not counted).
    """

    y: np.ndarray
    H: np.ndarray
    R: np.ndarray
    kind: str
    tag: str = ""
    gated: bool = True


class ModelContext(NamedTuple):
    """What a model may need beyond the nominal state and the measurement.

    Attributes
    ----------
    w_ib_b : ndarray, shape (3,)
        Raw (not bias-corrected) gyroscope sample at the measurement time, rad/s.
    w_ie_n : ndarray, shape (3,)
        Earth rate in ``n``, rad/s.
    ecef : filters.models.pseudorange.EcefOrigin or None
        Rotation and origin that place ``n`` in ECEF (pseudorange model only).
    blocks : mapping of str to ndarray, or None
        Nominal values of the layout's Gauss–Markov blocks (name → shape (size,)); None when the
        layout has none (:class:`filters.errorstate.GaussMarkovBlock`).
    P : ndarray, shape (n, n), or None
        The filter's error covariance at the measurement time, read-only (the models whose
        pseudo-measurement depends on the prior need it: :mod:`filters.models.shadow`).
    """

    w_ib_b: np.ndarray
    w_ie_n: np.ndarray
    ecef: object | None = None
    blocks: object | None = None
    P: np.ndarray | None = None


def default_models() -> dict:
    """Registry ``measurement type -> model function`` used when a filter is given none."""
    from filters import measurements as m
    from filters.models import baro, doppler, gnss, los, mag, pseudorange, shadow

    return {
        doppler.PseudorangeRate: doppler.pseudorange_rate,
        m.GnssPosition: gnss.position,
        m.GnssVelocity: gnss.velocity,
        m.MagHeading: mag.heading,
        m.LosMeasurement: los.chief_los,
        m.LosToFather: los.father_los,
        m.Pseudorange: pseudorange.pseudorange,
        m.BaroAltitude: baro.altitude,
        shadow.StreetShadow: shadow.shadow_match,
        shadow.MappedPseudorange: shadow.mapped_pseudorange,
    }
