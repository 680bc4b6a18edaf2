"""GNSS shadow matching in a straight street: which satellites are tracked tells where the
receiver is across the street.

A satellite at elevation ``el`` and azimuth ``az`` clears the wall on its side of a street of
half-width ``w`` (axis azimuth ``α``, centreline at cross-track offset 0, positive to the right
of the axis direction) only when the horizontal distance to that wall exceeds
``A·k``, with ``A = H − h`` the wall top above the antenna and ``k = |sin(az − α)| / tan el``.
For a receiver at cross-track offset ``s`` that is

- a satellite to the right (``sin(az − α) > 0``, side ``σ = +1``): visible ⇔ ``s < b = w − A k``;
- to the left (``σ = −1``): visible ⇔ ``s > b = −(w − A k)``;

i.e. visible ⇔ ``σ (b − s) > 0``. Each tracked satellite is an upper or lower bound on ``s``,
each satellite of the almanac that is above the horizon but not tracked the opposite bound —
whatever the heading: this is what a camera LOS to a father ahead along the street cannot give
(docs/son.md, "What is observable").

The model. The threshold ``b`` is uncertain: the filter's height (``P_hh``), the map's wall
height (``σ_H``) and the signal's edge (diffraction and the antenna's pattern blur the wall's
edge by ``σ_el``) give ``σ_b² = k² (σ_H² + P_hh) + (A |sin(az − α)| / sin² el)² σ_el²``, and a
satellite may be tracked or lost against the geometry (a reflection, a fade) with probability
``ε``: ``P(visible | s) = ε + (1 − 2ε) Φ(σ (b − s) / σ_b)``. The satellites of one side share
that wall's position error (``σ_wall``, the map): the product of their terms and of the wall
itself (the antenna is on the street's side of it) is convolved with ``N(0, σ_wall²)`` once;
the epoch's likelihood is the product of the two walls' (:func:`likelihood`).

The update. The likelihood is not Gaussian (a product of steps), and it is nearly the same at
every epoch (the satellites move by ~0.01°/s). The model computes, on a grid over the street,
the posterior of ``s`` under the filter's Gaussian marginal ``N(ŝ, P_ss)`` and returns the
scalar pseudo-measurement of ``s`` whose Kalman update gives that posterior's mean and variance
(moment matching, as in the truncated-density approach to inequality constraints). Applying
the same constraint at every epoch would shrink the variance without new information (a
Gaussian truncated to ``±√3σ`` keeps 66 % of its variance, every time) and count the map's
error once per epoch. Hence two rules:

- an epoch is applied only when the pattern rules out more than ``apply_above`` of the prior
  (``1 − ∫ prior·L / max L``): once the estimate agrees with the pattern nothing more is
  taken from it, until the other measurements or the drift move the estimate out again;
- an epoch whose posterior is not tighter than ``min_gain · P_ss`` is not applied either:
  one satellite contradicting a tight prior leaves the posterior where the prior is (its
  outlier probability ``ε`` outweighs the prior's tail), and forcing a shrink there at every
  epoch would walk the estimate away after a persistent reflection;
- the posterior variance is floored at the variance of the likelihood alone over the street
  (what the constraint itself says: ``width²/12`` for a sharp interval) or, when the prior is
  already tighter than that, at ``shrink_floor · P_ss``.

The grid covers the street and the prior (±6σ, spacing ≤ σ/4), so that a filter that has left
the street is brought back to it, and the share ruled out is against the prior's analytic
normaliser (its mass beyond the walls counts as ruled out). The satellites' height terms
(``σ_H``, ``P_hh``) are shared by all of them but counted per satellite: a mild over-sharpening
of the edges, smaller than the wall's (``k ≤ 0.4`` for the high satellites that matter).

``ctx.P`` (the filter's error covariance at the measurement time) is required: the pseudo-
measurement depends on the prior by construction, and it is exempt from the χ² gate
(``Linearization.gated = False``): the outlier probability ``ε`` and the rules above are its
robustness. A tight prior far beyond a wall (a conflict the Gaussian cannot resolve) is not
updated: the filter's own LOS recovery handles a son that has drifted that far.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.special import ndtr

from filters.measurements import _scalar
from filters.models import Linearization, ModelContext
from filters.so3 import skew

__all__ = ["StreetShadow", "shadow_match", "cross_track_offset", "likelihood", "SHADOW_GRID", "MappedPseudorange",
           "mapped_pseudorange", "visible_probability"]

#: grid points of the posterior over the street (more when the prior is narrow or outside it)
SHADOW_GRID = 401
#: at most this many grid points
SHADOW_GRID_MAX = 4001


def _vec(name: str, value, n: int | None = None) -> np.ndarray:
    a = np.array(value, dtype=float)
    if a.ndim != 1 or (n is not None and a.shape[0] != n):
        raise ValueError(f"StreetShadow.{name}: expected a 1-D array{'' if n is None else f' of {n}'}, "
                         f"got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"StreetShadow.{name}: contains NaN or inf")
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)  # arrays: compare fields explicitly
class StreetShadow:
    """The satellites tracked and not tracked at one epoch, against a straight street.

    Parameters
    ----------
    t : float
        Epoch, s.
    axis_azimuth : float
        Street axis azimuth in ``n``, rad.
    center_ne : (2,) m
        A point of the street's centreline (north, east in ``n``).
    half_width_m : float
        Half the street's width, m (> 0).
    wall_top_d_m : float
        Down coordinate of the wall tops in ``n``, m (negative: above the origin).
    elevation, azimuth : (S,) rad
        The satellites' elevation (> 0) and azimuth in ``n``.
    visible : (S,) bool
        Tracked (True) or above the horizon and not tracked (False).
    sigma_wall_m, sigma_height_m : float
        Map accuracy: each wall's position and the wall height, 1σ, m.
    sigma_edge_deg : float
        Blur of the wall's edge seen from the antenna (diffraction, antenna pattern), 1σ, deg.
    outlier_prob : float
        ``ε``: probability that a satellite is tracked or lost against the geometry, in [0, 0.5).
    shrink_floor : float
        Smallest posterior-to-prior variance ratio one epoch may impose when the prior is
        already tighter than the constraint alone, in (0, 1).
    min_gain : float
        An epoch whose posterior variance is not below ``min_gain`` × the prior's is not
        applied, in [``shrink_floor``, 1).
    apply_above : float
        Apply the epoch only when the pattern rules out more than this share of the prior, in
        [0, 1).
    lever_arm_b : (3,) m
        GNSS antenna in body axes, from the body origin (the walls hide the antenna's sky).
    """

    t: float
    axis_azimuth: float
    center_ne: np.ndarray
    half_width_m: float
    wall_top_d_m: float
    elevation: np.ndarray
    azimuth: np.ndarray
    visible: np.ndarray
    sigma_wall_m: float = 0.5
    sigma_height_m: float = 1.0
    sigma_edge_deg: float = 0.5
    outlier_prob: float = 0.02
    shrink_floor: float = 0.9
    min_gain: float = 0.9
    apply_above: float = 0.3
    lever_arm_b: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def __post_init__(self) -> None:
        for name in ("t", "axis_azimuth", "wall_top_d_m", "outlier_prob", "shrink_floor", "min_gain", "apply_above"):
            _scalar(self, name)
        for name in ("half_width_m", "sigma_wall_m", "sigma_height_m", "sigma_edge_deg"):
            _scalar(self, name, positive=True)
        if not 0.0 <= self.outlier_prob < 0.5:
            raise ValueError(f"StreetShadow.outlier_prob: must be in [0, 0.5), got {self.outlier_prob}")
        if not 0.0 < self.shrink_floor < 1.0:
            raise ValueError(f"StreetShadow.shrink_floor: must be in (0, 1), got {self.shrink_floor}")
        if not self.shrink_floor <= self.min_gain < 1.0:
            raise ValueError(f"StreetShadow.min_gain: must be in [shrink_floor, 1), got {self.min_gain}")
        if not 0.0 <= self.apply_above < 1.0:
            raise ValueError(f"StreetShadow.apply_above: must be in [0, 1), got {self.apply_above}")
        object.__setattr__(self, "center_ne", _vec("center_ne", self.center_ne, 2))
        object.__setattr__(self, "lever_arm_b", _vec("lever_arm_b", self.lever_arm_b, 3))
        el = _vec("elevation", self.elevation)
        S = el.shape[0]
        object.__setattr__(self, "elevation", el)
        object.__setattr__(self, "azimuth", _vec("azimuth", self.azimuth, S))
        vis = np.array(self.visible)
        if vis.shape != (S,) or vis.dtype != bool:
            raise ValueError(f"StreetShadow.visible: expected a bool array of {S}, got {vis.dtype} {vis.shape}")
        vis.setflags(write=False)
        object.__setattr__(self, "visible", vis)
        if S and not (np.all(el > 0.0) and np.all(el < 0.5 * math.pi)):
            raise ValueError("StreetShadow.elevation: every elevation must be in (0, 90) deg")

    @property
    def cross_axis_n(self) -> np.ndarray:
        """Unit vector of increasing cross-track offset (to the right of the axis), NED, (3,)."""
        a = self.axis_azimuth
        return np.array([-math.sin(a), math.cos(a), 0.0])


def cross_track_offset(p_n: np.ndarray, meas: StreetShadow) -> float:
    """Signed cross-track offset of the point ``p_n`` (NED, m) from the street's centreline, m."""
    e = meas.cross_axis_n
    return float(e[0] * (p_n[0] - meas.center_ne[0]) + e[1] * (p_n[1] - meas.center_ne[1]))


def _gauss_smooth(L: np.ndarray, ds: float, sigma: float) -> np.ndarray:
    """``L`` convolved with ``N(0, σ²)`` on a uniform grid of spacing ``ds`` (edges extended)."""
    r = int(math.ceil(4.0 * sigma / ds))
    if r == 0:
        return L
    x = np.arange(-r, r + 1) * ds
    ker = np.exp(-0.5 * (x / sigma) ** 2)
    ker /= ker.sum()
    padded = np.concatenate([np.full(r, L[0]), L, np.full(r, L[-1])])
    return np.convolve(padded, ker, mode="valid")


def antenna_n(state, meas: StreetShadow) -> tuple[np.ndarray, np.ndarray]:
    """The antenna's NED position ``p_n + C_nb r_b`` and the lever arm in NED ``C_nb r_b``, m, (3,)."""
    r_n = state.C_nb @ meas.lever_arm_b
    return state.p_n + r_n, r_n


def wall_thresholds(meas: StreetShadow, h_above_wall_m: float, var_h: float):
    """Per satellite: the side of its wall (+1 right, −1 left), the cross-track offset ``b`` (m)
    where it crosses that wall's top, the 1σ of ``b`` without the wall's position error (m) and
    whether the walls can block it at all (not along the axis); each (S,).

    ``b = side (w − A k)``, ``k = |sin(az − α)| / tan el``; ``σ_b² = k² (σ_H² + var_h) +
    (A |sin(az − α)| / sin² el · σ_el)²`` (module docstring).
    """
    A = float(h_above_wall_m)
    el = meas.elevation
    sin_rel = np.sin(meas.azimuth - meas.axis_azimuth)
    side = np.where(sin_rel >= 0.0, 1.0, -1.0)
    k = np.abs(sin_rel) / np.tan(el)
    b = side * (meas.half_width_m - A * k)
    db_del = A * np.abs(sin_rel) / np.sin(el) ** 2
    sig_b = np.sqrt(k**2 * (meas.sigma_height_m**2 + var_h) + (db_del * math.radians(meas.sigma_edge_deg)) ** 2)
    return side, b, np.maximum(sig_b, 1e-3), np.abs(sin_rel) > 1e-6


def likelihood(meas: StreetShadow, s: np.ndarray, h_above_wall_m: float, var_h: float) -> np.ndarray:
    """``P(pattern | s)`` on a uniform grid of cross-track offsets (up to a constant).

    The satellites of one side share that wall's map error: their product is convolved with
    ``N(0, σ_wall²)`` (counting it once per satellite instead would make several edges near
    each other look sharper than the map allows).

    Parameters
    ----------
    meas : StreetShadow
    s : (G,) m
        Cross-track offsets, uniformly spaced, increasing.
    h_above_wall_m : float
        ``A``: wall top above the antenna, m (≤ 0: above the walls, no information).
    var_h : float
        The filter's height variance, m².

    Returns
    -------
    (G,) ndarray
        Likelihood, the street's own bound included; all ones when nothing is informative.
    """
    s = np.asarray(s, dtype=float)
    A = float(h_above_wall_m)
    if A <= 0.0:
        return np.ones_like(s)
    ds = float(s[1] - s[0]) if s.size > 1 else 1.0
    w = meas.half_width_m
    eps = meas.outlier_prob
    side_i, b, sig_b, informative = wall_thresholds(meas, A, var_h)
    # P(tracked | s) of every satellite at every grid point, (S, G): visible ⇔ side (b − s) > 0
    p = ndtr(side_i[:, None] * (b[:, None] - s[None, :]) / sig_b[:, None])
    terms = eps + (1.0 - 2.0 * eps) * np.where(meas.visible[:, None], p, 1.0 - p)
    out = np.ones_like(s)
    for side in (1.0, -1.0):
        # the antenna is on the street's side of this wall: a sharp bound moved by the map error
        Ls = (w - side * s > 0.0).astype(float)
        rows = informative & (side_i == side)
        if rows.any():
            Ls *= np.prod(terms[rows], axis=0)
        out *= _gauss_smooth(Ls, ds, meas.sigma_wall_m)
    return out


def shadow_match(state, meas: StreetShadow, layout, ctx: ModelContext) -> Linearization:
    """Moment-matched pseudo-measurement of the cross-track offset.

    Parameters
    ----------
    state : filters.ins.NavState
    meas : StreetShadow
    layout : filters.errorstate.StateLayout
    ctx : ModelContext
        ``P``: the filter's error covariance at ``meas.t`` (required).

    Returns
    -------
    Linearization
        ``y`` (1,) m; ``H`` (1, n): the cross-track direction on ``δp`` and the antenna lever
        arm's ``−eᵀ [C_nb r ×]`` on ``δθ``; ``R`` (1, 1) m²; empty (0 rows) when the epoch
        brings nothing; ``gated=False``.
    """
    n = layout.dim
    empty = Linearization(np.zeros(0), np.zeros((0, n)), np.zeros((0, 0)), "shadow", gated=False)
    if ctx.P is None:
        raise ValueError("shadow_match: needs the filter's covariance in ModelContext.P")
    p = layout.p
    e = meas.cross_axis_n
    p_ant, r_n = antenna_n(state, meas)
    H = np.zeros((1, n))
    H[0, p] = e
    H[0, layout.att] = -e @ skew(r_n)  # δp_ant = δp − [C r ×] δθ
    P0 = float(H[0] @ np.asarray(ctx.P) @ H[0])
    s0 = cross_track_offset(p_ant, meas)
    var_h = float(np.asarray(ctx.P)[p.start + 2, p.start + 2])
    A = -meas.wall_top_d_m + float(p_ant[2])  # wall top above the antenna (down axis)
    if A <= 0.0 or not P0 > 0.0:
        return empty
    sd0 = math.sqrt(P0)
    street = meas.half_width_m + 4.0 * meas.sigma_wall_m
    # the likelihood on the street's grid (it is ~0 beyond: the walls), the posterior on a grid
    # that also covers the prior wherever it is (a filter that left the street comes back to
    # it) and resolves it (spacing ≤ σ/4); the likelihood is smooth on the street grid's scale
    s_st = np.linspace(-street, street, SHADOW_GRID)
    L_st = likelihood(meas, s_st, A, var_h)
    Lmax = float(L_st.max())
    if not Lmax > 0.0 or not np.all(np.isfinite(L_st)):
        return empty
    lo, hi = min(-street, s0 - 6.0 * sd0), max(street, s0 + 6.0 * sd0)
    ds = min(float(s_st[1] - s_st[0]), 0.25 * sd0)
    G = int(min(max(SHADOW_GRID, math.ceil((hi - lo) / ds) + 1), SHADOW_GRID_MAX))
    if G == SHADOW_GRID and lo == -street and hi == street:
        s, ds, L = s_st, float(s_st[1] - s_st[0]), L_st
    else:
        s, ds = np.linspace(lo, hi, G, retstep=True)
        L = np.interp(s, s_st, L_st, left=0.0, right=0.0)  # beyond the walls
    # in logs: a tight prior far from the street would underflow
    log_post = -0.5 * (s - s0) ** 2 / P0 + np.log(np.maximum(L / Lmax, 1e-300))
    top = float(log_post.max())
    post = np.exp(log_post - top)
    z = float(post.sum())
    # the share of the prior the pattern rules out (against the prior's own normaliser: its mass
    # off the grid is ruled out too); small once an earlier epoch applied the pattern
    log_kept = top + math.log(z * ds) - 0.5 * math.log(2.0 * math.pi * P0)
    if 1.0 - math.exp(min(log_kept, 0.0)) < meas.apply_above:
        return empty
    m1 = float(post @ s / z)
    V1 = float(post @ (s - m1) ** 2 / z)
    if meas.min_gain * P0 <= V1:
        # not tighter than the prior: an isolated contradiction (one satellite against a tight
        # prior, whose ε keeps the posterior where the prior is) is not information to apply
        return empty
    # never tighter than what the constraint alone says over the whole street (the Gaussian
    # approximation forgets the constraint's shape, see the module docstring)
    zl = float(L_st.sum())
    VL = float(L_st @ (s_st - float(L_st @ s_st / zl)) ** 2 / zl)
    V1 = max(V1, min(VL, meas.shrink_floor * P0))
    R = P0 * V1 / (P0 - V1)
    y = (m1 - s0) * (P0 + R) / P0
    return Linearization(np.array([y]), H, np.array([[R]]), "shadow", gated=False)


@dataclass(frozen=True, eq=False)
class MappedPseudorange:
    """A pseudorange whose noise accounts for the chance that the walls hide its satellite
    (3-D-mapping-aided weighting): a satellite the street's geometry says is blocked at the
    filter's position is tracked, if at all, through a reflection, whose excess path (metres to
    tens of metres) a line-of-sight model does not have.

    Parameters
    ----------
    pr : filters.measurements.Pseudorange
    street : StreetShadow
        The street (its ``elevation``, ``azimuth`` and ``visible`` are those of this one
        satellite, tracked).
    sigma_nlos_m : float
        1σ of a reflection's excess path, m (> 0).
    """

    pr: object
    street: StreetShadow
    sigma_nlos_m: float = 15.0

    def __post_init__(self) -> None:
        _scalar(self, "sigma_nlos_m", positive=True)
        if self.street.elevation.shape != (1,):
            raise ValueError("MappedPseudorange.street: expected the geometry of one satellite")

    @property
    def t(self) -> float:
        return self.pr.t


def visible_probability(state, meas: StreetShadow, P: np.ndarray, layout) -> float:
    """Probability that the one satellite of ``meas`` clears its wall, over the filter's
    Gaussian cross-track marginal (closed form: ``Φ(σ (b − ŝ) / √(σ_b² + σ_wall² + P_ss))``)."""
    e = meas.cross_axis_n
    p_ant, _ = antenna_n(state, meas)
    A = -meas.wall_top_d_m + float(p_ant[2])
    if A <= 0.0:
        return 1.0
    P_pp = np.asarray(P)[layout.p, layout.p]
    side, b, sig_b, informative = wall_thresholds(meas, A, float(P_pp[2, 2]))
    if not informative[0]:
        return 1.0
    var = float(sig_b[0]) ** 2 + meas.sigma_wall_m**2 + float(e @ P_pp @ e)
    s0 = cross_track_offset(p_ant, meas)
    return float(ndtr(float(side[0]) * (float(b[0]) - s0) / math.sqrt(var)))


def mapped_pseudorange(state, meas: MappedPseudorange, layout, ctx: ModelContext) -> Linearization:
    """:func:`filters.models.pseudorange.pseudorange` with ``R + (1 − P_vis) σ_nlos²``."""
    from filters.models.pseudorange import pseudorange

    lin = pseudorange(state, meas.pr, layout, ctx)
    if ctx.P is None:
        raise ValueError("mapped_pseudorange: needs the filter's covariance in ModelContext.P")
    p_vis = visible_probability(state, meas.street, ctx.P, layout)
    R = lin.R + (1.0 - p_vis) * meas.sigma_nlos_m**2
    return lin._replace(R=R)
