"""Template matching by normalised cross-correlation, with sub-pixel peaks and a covariance.

The paper's eqs. (3) and (5) are OpenCV's ``TM_CCOEFF_NORMED`` score (zero-mean NCC of the
template against each image patch); :func:`match_template` evaluates it with
``cv2.matchTemplate`` over a *search region* and returns the maximum γmax, its integer and
sub-pixel position and a 2×2 pixel covariance.

Conventions
-----------
* Pixels: ``u`` right, ``v`` down, origin at the centre of the top-left pixel.
* A template's reference point is its geometric centre ``((w-1)/2, (h-1)/2)``; positions in
  and out of this module are positions of that centre in the image. (Database templates and
  templates cut by :mod:`vision.template` are centred on the target.)
* A search region bounds the *template-centre positions* searched, not the pixels read: the
  50×50 tracking window of the paper means "the target centre lies within ±25 px of the
  prediction" (its Section 5.4), so the pixels read extend half a template beyond it. The
  score is also computed one position beyond the region on each side (where the image allows)
  so that a peak on the region's edge can still be refined to sub-pixel.

Sub-pixel peak and covariance (beyond the paper)
------------------------------------------------
Around the integer maximum the score surface is approximated from its 3×3 neighbourhood by a
quadratic (``subpixel='quadratic'``: central-difference gradient ``g`` and Hessian ``H``,
Newton step ``-H⁻¹g``) or by a quadratic in ``log γ`` (``'gaussian'``). For an image
``I = a·T(x-δ) + n`` with white noise, the least-squares (Cramér–Rao) translation covariance is
``σ² (a² Σ∇T∇Tᵀ)⁻¹``, and both factors can be read off the score surface: its Hessian at the
peak is ``-Σ∇T∇Tᵀ/‖T̃‖²`` and its height gives the noise-to-signal ratio
``σ²/(a²‖T̃‖²) = (1-γmax²)/(γmax² N)`` (N template pixels). Hence

    cov_uv = k · (1-γmax²)/(γmax² N) · (-H)⁻¹ + floor² · I

with ``k`` calibrated once on synthetic frames with known white noise (see
``tests/vision/test_matching.py``, which checks that the normalised squared error averages 2)
and ``floor`` (default 0.01 px) keeping it positive definite. ``γmax`` in the ratio is the
height of the fitted surface at the sub-pixel peak, not the integer sample, whose loss is only
sampling. A residual that is not white (clutter, a background gradient under the template, a
changed appearance) moves the peak more than white noise of the same power would;
:func:`residual_inflation` measures that from the residual's autocorrelation and scales the
covariance up (1 for white noise). With it the normalised squared error stays ≈ 2 also on a
40-grey-level background gradient, where the bias (0.02–0.04 px) dominates at low noise.

Measured sub-pixel accuracy on noise-free synthetic targets (5×3.5 to 15×10 px, random
sub-pixel positions): 0.01–0.03 px RMS with ``'gaussian'``, 0.01–0.05 px with
``'quadratic'``, 0.29 px (uniform ±0.5) with ``'none'``. Because
``1-γmax²`` also grows when the template no longer fits the target (appearance change), the
covariance grows with mismatch, which is the honest direction.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import cv2
import numpy as np

__all__ = [
    "MatchResult",
    "SUBPIXEL_METHODS",
    "TM_COV_SCALE",
    "match_candidates",
    "hat_response",
    "match_template",
    "ncc_covariance",
    "residual_inflation",
    "second_peak",
    "subpixel_peak",
    "template_center",
]

SUBPIXEL_METHODS = ("quadratic", "gaussian", "none")

#: Calibrated scale ``k`` of the NCC covariance (module docstring). With k = 1 the mean
#: normalised squared error was 1.35–1.86 (instead of 2) over 5–25 px cross/ellipse targets
#: and white noise σ = 4–16 grey levels with the Gaussian sub-pixel fit: the 3-point secant
#: underestimates the peak curvature a little. k = 0.8 centres it (test_matching.py).
TM_COV_SCALE = 0.8

_NAN2 = (float("nan"), float("nan"))


@dataclass(frozen=True)
class MatchResult:
    """Outcome of one template search.

    Attributes
    ----------
    ok : bool
        A finite maximum was found (says nothing about the threshold: the caller checks it).
    score : float
        γmax, the maximum NCC score in the search region (NaN if not ``ok``).
    uv : tuple of float
        Sub-pixel position of the template centre at the maximum, px (image coordinates).
    uv_int : tuple of float
        Position of the integer maximum (template centre; half-integer for even template sizes).
    cov_uv : ndarray, shape (2, 2)
        Covariance of ``uv``, px² (NaN if not ``ok``).
    hessian : ndarray, shape (2, 2)
        Hessian of the score surface at the peak, px⁻² (``[[d²/du², d²/dudv], ...]``).
    at_image_border : bool
        The maximum is at a position where the template touches the image edge: the target may
        be cut by the frame, so the caller should not trust it.
    n_positions : int
        Number of template positions evaluated in the search region.
    score2 : float
        Highest score of the search region outside a disk of ``unique_radius_px`` around the
        maximum (the strongest *other* peak: a look-alike or a ridge such as a horizon the
        template slides along); NaN when not asked for or when no position lies outside.
    uv2 : tuple of float
        Position of that other peak (template centre at its integer maximum, image
        coordinates, px); NaN when ``score2`` is.
    reason : str or None
        Why there is no maximum: ``'template_too_large'``, ``'flat_template'``,
        ``'region_outside_image'`` (the region does not intersect the image),
        ``'region_at_border'`` (it does, but the template cannot be placed there without
        leaving the image), ``'masked'`` (every position overlaps masked pixels),
        ``'no_finite_score'``.
    """

    ok: bool
    score: float
    uv: tuple[float, float]
    uv_int: tuple[float, float]
    cov_uv: np.ndarray
    hessian: np.ndarray
    at_image_border: bool
    n_positions: int
    reason: str | None = None
    score2: float = float("nan")
    uv2: tuple[float, float] = (float("nan"), float("nan"))


def _fail(reason: str, n: int = 0) -> MatchResult:
    nan22 = np.full((2, 2), np.nan)
    return MatchResult(False, float("nan"), _NAN2, _NAN2, nan22, nan22, False, n, reason)


def template_center(template_shape: tuple[int, int]) -> tuple[float, float]:
    """Reference point ``(cu, cv)`` of a template of shape ``(h, w)``: its geometric centre."""
    h, w = template_shape[:2]
    return (w - 1) / 2.0, (h - 1) / 2.0


def _second_diff(zm: float, z0: float, zp: float) -> tuple[float, float]:
    """1-D central gradient and curvature of three samples at -1, 0, +1."""
    return 0.5 * (zp - zm), zp - 2.0 * z0 + zm


def subpixel_peak(
    z: np.ndarray, method: str = "quadratic"
) -> tuple[float, float, np.ndarray, np.ndarray, float]:
    """Sub-pixel offset of a peak from a 3×3 neighbourhood of scores.

    Parameters
    ----------
    z : ndarray, shape (3, 3)
        Scores around the integer maximum (``z[1, 1]``), rows = v, columns = u. Missing
        neighbours (outside the score map or masked) are NaN.
    method : {'quadratic', 'gaussian', 'none'}

    Returns
    -------
    du, dv : float
        Offset of the peak from the centre sample, px; each within [-0.5, 0.5].
    hessian : ndarray, shape (2, 2)
        Hessian of the *score* surface at the peak, px⁻² (NaN entries where undetermined).
    extra_var : ndarray, shape (2,)
        Extra variance, px², for axes that could not be refined (0.25 px² when the true peak
        lies beyond an edge of the neighbourhood, 1/12 px² when a neighbour is missing).
    z_peak : float
        Height of the fitted score surface at the sub-pixel peak (``z[1, 1]`` plus the
        quadratic gain ``g·δ + ½ δᵀHδ``), at most 1. It removes the loss of correlation that
        is due only to the integer sampling of the score map.
    """
    if method not in SUBPIXEL_METHODS:
        raise ValueError(f"subpixel method: {method!r} not in {SUBPIXEL_METHODS}")
    (z00, z01, z02), (z10, z0, z12), (z20, z21, z22) = np.asarray(z, dtype=float).tolist()
    du, dv, huu, huv, hvv, eu, ev, z_peak = _subpixel9(
        (z00, z01, z02, z10, z0, z12, z20, z21, z22), method)
    return du, dv, np.array([[huu, huv], [huv, hvv]]), np.array([eu, ev]), z_peak


def _axis_fit(zm: float, zp: float, w0: float, g: float, h: float) -> tuple[float, float]:
    """Separable 3-point parabola on one axis of :func:`_subpixel9`: (offset, extra variance)."""
    if not (math.isfinite(zm) and math.isfinite(zp)):
        return 0.0, 1.0 / 12.0
    if h < 0 and zm <= w0 and zp <= w0:
        return min(max(-g / h, -0.5), 0.5), 0.0
    # A neighbour is higher: the true maximum lies beyond the searched positions.
    return (0.5 if zp > zm else -0.5), 0.25


def _subpixel9(vals: tuple[float, ...], method: str) -> tuple[float, ...]:
    """:func:`subpixel_peak` of the nine scores ``z.ravel()`` (Python floats; ``method``
    already checked).

    Python floats: nine numbers, for which numpy's per-call overhead exceeds the arithmetic
    (this runs on every peak of every frame). Returns ``(du, dv, h_uu, h_uv, h_vv, extra_u,
    extra_v, z_peak)``; :func:`subpixel_peak` packs the Hessian and the extra variance into
    arrays.
    """
    z00, z01, z02, z10, z0, z12, z20, z21, z22 = vals
    fin = math.isfinite
    # Curvatures of the score itself, for the covariance, whatever the interpolation method.
    gu, huu = _second_diff(z10, z0, z12)
    gv, hvv = _second_diff(z01, z0, z21)
    huv = 0.25 * (z22 - z20 - z02 + z00)
    if method == "none":
        eu = 0.0 if (fin(z10) and fin(z12) and huu < 0) else 1.0 / 12.0
        ev = 0.0 if (fin(z01) and fin(z21) and hvv < 0) else 1.0 / 12.0
        return 0.0, 0.0, huu, huv, hvv, eu, ev, float(z0)

    if method == "gaussian" and all(v > 0 for v in vals if fin(v)) and z0 > 0:
        w00, w01, w02, w10, w0, w12, w20, w21, w22 = (math.log(v) if fin(v) else v for v in vals)
    else:  # log undefined for non-positive scores: the quadratic is the fallback
        w00, w01, w02, w10, w0, w12, w20, w21, w22 = vals
    lg_u, lh_uu = _second_diff(w10, w0, w12)
    lg_v, lh_vv = _second_diff(w01, w0, w21)
    lh_uv = 0.25 * (w22 - w20 - w02 + w00)

    du, eu = _axis_fit(w10, w12, w0, lg_u, lh_uu)
    dv, ev = _axis_fit(w01, w21, w0, lg_v, lh_vv)
    if eu == 0.0 and ev == 0.0 and fin(lh_uu) and fin(lh_uv) and fin(lh_vv):
        # Full 2-D Newton step when the surface is concave: it accounts for a tilted
        # (elongated, rotated) peak that the separable fit mis-places.
        det = lh_uu * lh_vv - lh_uv**2
        if lh_uu < 0 and det > 0:
            su = -(lh_vv * lg_u - lh_uv * lg_v) / det  # −H⁻¹ g of the 2×2 Hessian
            sv = -(lh_uu * lg_v - lh_uv * lg_u) / det
            if abs(su) <= 0.75 and abs(sv) <= 0.75:
                du, dv = min(max(su, -0.5), 0.5), min(max(sv, -0.5), 0.5)
    gain = 0.0
    if fin(huu) and fin(huv) and fin(hvv):
        gain = gu * du + gv * dv + 0.5 * (huu * du * du + 2.0 * huv * du * dv + hvv * dv * dv)
    z_peak = float(min(z0 + max(gain, 0.0), 1.0)) if fin(gain) else float(z0)
    return du, dv, huu, huv, hvv, eu, ev, z_peak


def ncc_covariance(
    score: float,
    hessian: np.ndarray,
    n_pixels: int,
    extra_var: np.ndarray | None = None,
    scale: float = TM_COV_SCALE,
    floor_px: float = 0.01,
) -> np.ndarray:
    """Pixel covariance of an NCC peak (module docstring for the derivation).

    Parameters
    ----------
    score : float
        γmax.
    hessian : ndarray, shape (2, 2)
        Hessian of the score surface at the peak, px⁻².
    n_pixels : int
        Number of template pixels N.
    extra_var : ndarray, shape (2,), optional
        Extra per-axis variance, px² (from :func:`subpixel_peak`).
    scale : float
        Calibration factor k.
    floor_px : float
        Standard deviation added isotropically for interpolation bias, px.

    Returns
    -------
    ndarray, shape (2, 2), px²
    """
    g = float(np.clip(score, 1e-3, 1.0 - 1e-6))
    nsr = (1.0 - g * g) / (g * g * max(int(n_pixels), 1))
    H = np.array(hessian, dtype=float)
    if H.shape != (2, 2):
        raise ValueError(f"hessian: expected shape (2, 2), got {H.shape}")
    e = None if extra_var is None else np.asarray(extra_var, dtype=float).ravel().tolist()
    return _ncc_cov(nsr, *H.ravel().tolist(), e, scale, floor_px)


def _ncc_cov(nsr: float, h00: float, h01: float, h10: float, h11: float, extra_var,
             scale: float, floor_px: float) -> np.ndarray:
    """:func:`ncc_covariance` from the noise-to-signal ratio and the Hessian's entries.

    ``extra_var`` is None or a sequence of two floats.
    """
    # Use the curvature that the surface really has; where an axis is flat or undetermined
    # (peak at an edge, masked neighbour) fall back to a 1 px² unit curvature. One peak per
    # match, every frame: scalar arithmetic, which costs less than the dozen small numpy
    # calls of the matrix form (tests/vision/test_matching.py keeps that form as reference).
    fin = math.isfinite
    a00, a01, a10, a11 = (-h00 if fin(h00) else 0.0, -h01 if fin(h01) else 0.0,
                          -h10 if fin(h10) else 0.0, -h11 if fin(h11) else 0.0)
    bad0, bad1 = not a00 > 1e-9, not a11 > 1e-9
    if bad0 or bad1:  # drop the cross term when an axis is undetermined
        a00, a11 = (1e-9 if bad0 else a00), (1e-9 if bad1 else a11)
        a01 = a10 = 0.0
    if a00 * a11 - a01 * a01 <= 1e-18 * max(a00 * a11, 1e-300):  # singular: the diagonal
        a01 = a10 = 0.0
    k = scale * nsr
    det = a00 * a11 - a01 * a10
    c00, c01, c10, c11 = k * a11 / det, -k * a01 / det, -k * a10 / det, k * a00 / det
    # An undetermined axis gets a variance of a pixel-scale order, not 1e9.
    if bad0:
        c00, c01, c10 = 1.0, 0.0, 0.0
    if bad1:
        c11, c01, c10 = 1.0, 0.0, 0.0
    if extra_var is not None:
        e0, e1 = extra_var
        c00, c11 = c00 + e0, c11 + e1
    off = 0.5 * (c01 + c10)
    f2 = floor_px * floor_px
    return np.array([[c00 + f2, off], [off, c11 + f2]])


_LAGS = tuple((dy, dx) for dy in range(0, 3) for dx in range(-2, 3) if (dy, dx) > (0, 0))


_LAG_PAD = 2  # the largest |lag| of _LAGS in either axis


def _lag_sum(r: np.ndarray, gx: np.ndarray, gy: np.ndarray) -> np.ndarray:
    """``Σ_d C_r(d) (A(d) + A(d)ᵀ)`` over :data:`_LAGS` (see :func:`residual_inflation`).

    ``C_r(d) = Σ r(x) r(x+d) / N`` and ``A(d) = Σ ∇T(x) ∇T(x+d)ᵀ``, each over the positions
    where ``x`` and ``x+d`` are both inside the (h, w) arrays. Computed for all lags at once
    on zero-padded copies (a product with a padded zero is the missing overlap term), in a
    few array operations instead of a Python loop of ~60 small ones: the same sums up to
    floating-point summation order.

    Parameters
    ----------
    r, gx, gy : ndarray, shape (h, w), float64
        Residual and template gradients.

    Returns
    -------
    ndarray, shape (2, 2)
    """
    return np.tensordot(_lag_autocorr(r), _lag_grad(gx, gy), axes=1)


_LAG_INDEX: dict = {}


def _lag_shifted(X: np.ndarray) -> np.ndarray:
    """``X(x + d)`` for every lag d of :data:`_LAGS` (zero outside), shape (L, h·w)."""
    h, w = X.shape
    p = _LAG_PAD
    idx = _LAG_INDEX.get((h, w))
    if idx is None:
        # Flat indices of x + d in the zero-padded array, one row per lag (per shape, once).
        yy, xx = np.mgrid[0:h, 0:w]
        idx = np.stack([((yy + dy + p) * (w + 2 * p) + xx + dx + p).ravel()
                        for dy, dx in _LAGS])
        _LAG_INDEX[(h, w)] = idx
    Z = np.zeros((h + 2 * p, w + 2 * p))
    Z[p:-p, p:-p] = X
    return Z.ravel()[idx]


def _lag_autocorr(r: np.ndarray) -> np.ndarray:
    """``C_r(d) = Σ r(x) r(x+d) / N`` for the lags of :data:`_LAGS`, shape (L,)."""
    return _lag_shifted(r) @ r.ravel() / r.size


def _lag_grad(gx: np.ndarray, gy: np.ndarray) -> np.ndarray:
    """``A(d) + A(d)ᵀ`` with ``A(d) = Σ ∇T(x) ∇T(x+d)ᵀ`` for the lags, shape (L, 2, 2): it
    depends on the template only (cached with it, :func:`_template_terms`)."""
    g = np.stack([gx.ravel(), gy.ravel()], axis=1)  # (n, 2)
    # M[l, b, a] = Σ g_b(x+d) g_a(x) = A(d)[a, b]
    M = np.stack([_lag_shifted(gx) @ g, _lag_shifted(gy) @ g], axis=1)
    return M + M.transpose(0, 2, 1)


_HAT_CACHE: dict = {}
_FLAT_CACHE: dict = {}


def _content_key(a: np.ndarray) -> tuple:
    """Cache key of an array's content: shape, dtype and bytes."""
    return a.shape, a.dtype.str, a.tobytes()


def _flat_template(tpl: np.ndarray, key: tuple | None = None) -> bool:
    """``std(tpl) < 1e-6``, cached by content (a template is matched over many frames);
    ``key``: ``_content_key(tpl)`` if the caller has it already."""
    if key is None:
        key = _content_key(tpl)
    hit = _FLAT_CACHE.get(key)
    if hit is None:
        hit = float(tpl.std()) < 1e-6
        if len(_FLAT_CACHE) >= _TERMS_CACHE_SIZE:
            _FLAT_CACHE.pop(next(iter(_FLAT_CACHE)))  # oldest first (insertion order)
        _FLAT_CACHE[key] = hit
    return hit


def _hat_template(tpl: np.ndarray, ksize_wh, polarity: str, shape: str,
                  key: tuple | None = None):
    """``(hat_response(tpl, ...), is_flat, content key of the response)``, cached by content
    (the same template is matched frame after frame until it is renewed); ``key``:
    ``_content_key(tpl)`` if the caller has it already."""
    key = (*(_content_key(tpl) if key is None else key), int(ksize_wh[0]), int(ksize_wh[1]),
           polarity, shape)
    hit = _HAT_CACHE.get(key)
    if hit is None:
        h = hat_response(tpl, ksize_wh, polarity, shape)
        h.setflags(write=False)
        hit = (h, float(h.std()) < 1e-6, _content_key(h))
        if len(_HAT_CACHE) >= _TERMS_CACHE_SIZE:
            _HAT_CACHE.pop(next(iter(_HAT_CACHE)))  # oldest first (insertion order)
        _HAT_CACHE[key] = hit
    return hit


_TERMS_CACHE: dict = {}
_TERMS_CACHE_SIZE = 16


class _Terms(NamedTuple):
    """Template-only terms of :func:`residual_inflation` (read-only arrays, float64)."""

    T: np.ndarray  # zero-mean template, (h, w)
    gx: np.ndarray  # its gradients, (h, w)
    gy: np.ndarray
    B: np.ndarray  # fit basis [T, ∂T/∂x, ∂T/∂y], (h·w, 3)
    B_pinv: np.ndarray  # its pseudo-inverse, (3, h·w)
    G: np.ndarray  # Σ ∇T∇Tᵀ, (2, 2)
    Gi: np.ndarray  # G⁻¹ (NaN when singular)
    AA: np.ndarray  # A(d) + A(d)ᵀ per lag, (L, 2, 2)
    AA4: np.ndarray  # the same as (L, 4)
    tt_mean: float  # mean(T²)
    gi_finite: bool  # G⁻¹ exists
    gi_trace: float  # trace(G⁻¹)


def _template_terms(template: np.ndarray, key: tuple | None = None):
    """The template-only terms of :func:`residual_inflation`, cached by content (``key``:
    ``_content_key(template)`` if the caller has it already).

    A track matches the same template frame after frame until it is renewed, so its
    zero-mean copy, gradients, fit basis ``B = [T, ∂T/∂x, ∂T/∂y]`` with its pseudo-inverse
    ``G = Σ ∇T∇Tᵀ`` with its inverse and the lagged gradient products ``A(d) + A(d)ᵀ`` of
    :func:`_lag_sum` are computed once per template instead of once per match.

    Returns
    -------
    _Terms or None
        None for a flat template; G⁻¹ is NaN when G is singular (det ≤ 0).
    """
    if key is None:
        key = _content_key(template)
    hit = _TERMS_CACHE.get(key)
    if hit is not None:
        return hit[0]
    T = template.astype(np.float64)
    T = T - T.mean()
    if float((T * T).sum()) <= 0:
        out = None
    else:
        gy, gx = np.gradient(T)
        B = np.stack([T.ravel(), gx.ravel(), gy.ravel()], axis=1)
        G = np.array([[(gx * gx).sum(), (gx * gy).sum()], [(gx * gy).sum(), (gy * gy).sum()]])
        det_ok = np.linalg.det(G) > 0
        Gi = np.linalg.inv(G) if det_ok else np.full((2, 2), np.nan)
        AA = _lag_grad(gx, gy)
        arrays = (T, gx, gy, B, np.linalg.pinv(B), G, Gi, AA, AA.reshape(-1, 4))
        for x in arrays:
            x.setflags(write=False)
        out = _Terms(*arrays, float((T * T).mean()), bool(np.isfinite(Gi[0, 0])),
                     float(Gi[0, 0] + Gi[1, 1]))
    if len(_TERMS_CACHE) >= _TERMS_CACHE_SIZE:
        _TERMS_CACHE.pop(next(iter(_TERMS_CACHE)))  # oldest first (insertion order)
    _TERMS_CACHE[key] = (out,)
    return out


def residual_inflation(patch: np.ndarray, template: np.ndarray) -> float:
    """Variance inflation for a spatially correlated match residual (≥ 1).

    The covariance of :func:`ncc_covariance` assumes the residual ``r = Ĩ − a·T̃ − b·∇T̃`` (image
    patch minus the scaled, slightly shifted template, all zero-mean) is white. Clutter, a changed background inside
    the template or a slightly different target appearance make it correlated. The shift
    estimate is ``δ ≈ (a G)⁻¹ Σ ∇T r`` with ``G = Σ ∇T∇Tᵀ``, so its covariance is the sandwich
    ``G⁻¹ [Σ_d C_r(d) A(d)] G⁻¹ / a²`` with ``C_r(d)`` the residual's autocovariance at lag
    ``d`` and ``A(d) = Σ ∇T(x)∇T(x+d)ᵀ``; for a white residual it reduces to
    ``C_r(0) G⁻¹ / a²``. The ratio of the two traces, over lags up to 2 px, is returned
    (clipped to [1, 25]); it is ~1 on white noise, so the white-noise calibration is kept.

    Parameters
    ----------
    patch : ndarray, shape (h, w)
        Image pixels under the template at the peak.
    template : ndarray, shape (h, w)

    Returns
    -------
    float
    """
    return _inflation(patch, template, None)


def _inflation(patch: np.ndarray, template: np.ndarray, key: tuple | None) -> float:
    """:func:`residual_inflation`; ``key``: ``_content_key(template)`` if the caller (the
    matcher) has it already."""
    if patch.shape != template.shape or min(patch.shape) < 5:
        return 1.0
    P = patch.astype(np.float64)
    # Means as add.reduce / n (what np.mean computes, without its Python wrapper; this runs
    # on every peak of every frame), P made zero-mean in place on its own copy.
    P -= np.add.reduce(P, axis=None) / P.size
    terms = _template_terms(template, key)
    if terms is None:
        return 1.0
    # Residual after the template *and* a small shift of it (its gradients) are fitted: the
    # sub-pixel offset of the integer peak is signal, not residual.
    coef = terms.B_pinv @ P.ravel()  # the least-squares fit (B's pseudo-inverse, cached)
    r = (P.ravel() - terms.B @ coef).reshape(P.shape)
    rr = r * r
    c0 = float(np.add.reduce(rr, axis=None) / rr.size)
    # No residual to speak of (round-off only): nothing to inflate.
    if c0 <= 1e-10 * terms.tt_mean or not terms.gi_finite:
        return 1.0
    S = c0 * terms.G + (_lag_autocorr(r) @ terms.AA4).reshape(2, 2)  # = _lag_sum(r, gx, gy)
    m00, _, _, m11 = (terms.Gi @ S @ terms.Gi).ravel().tolist()
    ratio = (m00 + m11) / (c0 * terms.gi_trace)  # the trace as np.trace sums it
    return min(max(ratio, 1.0), 25.0)


class _ScoreMap(NamedTuple):
    """NCC scores of one search, with the geometry to map them back to image pixels.

    (A named tuple: built once per search, and cheaper to build than a frozen dataclass.)
    """

    R: np.ndarray  # scores incl. the 1-position ring, NaN where invalid
    xa: int  # top-left position of R[0, 0] in image template-top-left coordinates
    ya: int
    r0: int  # the nominal region inside R
    c0: int
    nr: int
    nc: int
    x_max: int  # largest feasible top-left position in the image
    y_max: int
    cu: float  # template centre offset
    cv: float
    n_pix: int  # template pixels
    crop: np.ndarray  # the image pixels read (float32)
    tpl: np.ndarray  # the template (float32)
    tpl_key: tuple  # its _content_key


def hat_response(patch: np.ndarray, ksize_wh: tuple[int, int], polarity: str,
                 shape: str = "rect") -> np.ndarray:
    """Local-contrast image for background-invariant matching (``prefilter='hat'``).

    ``'dark'``: bottom-hat ``closing − I`` (a dark target becomes a positive blob on ~0),
    ``'bright'``: top-hat ``I − opening``. Rectangular all-ones element of ``ksize_wh`` px,
    replicated border. (No "either sign" variant: with an element as large as a small
    template, bottom-hat + top-hat = closing − opening is nearly constant over it; a target of
    unclear polarity is matched in grey levels instead.) ``shape='lines'``: the background is
    the union of openings by a horizontal and a vertical line of those lengths
    (:func:`vision.morphology.line_hat_filter`: thin elongated clutter is removed too).
    """
    p = patch if patch.dtype == np.float32 else patch.astype(np.float32)
    if shape == "lines":
        from vision.morphology import line_hat_filter

        return line_hat_filter(p, ksize_wh, polarity)
    if shape != "rect":
        raise ValueError(f"shape: {shape!r} must be 'rect' or 'lines'")
    se = cv2.getStructuringElement(cv2.MORPH_RECT, (int(ksize_wh[0]), int(ksize_wh[1])))
    if polarity == "dark":
        return cv2.morphologyEx(p, cv2.MORPH_BLACKHAT, se, borderType=cv2.BORDER_REPLICATE)
    if polarity == "bright":
        return cv2.morphologyEx(p, cv2.MORPH_TOPHAT, se, borderType=cv2.BORDER_REPLICATE)
    raise ValueError(f"polarity: {polarity!r} must be 'dark' or 'bright'")


def _hat_window(patch: np.ndarray, ksize_wh: tuple[int, int], polarity: str, shape: str,
                rows: slice, cols: slice) -> np.ndarray:
    """``hat_response(patch, ksize_wh, polarity, shape)[rows, cols]`` (the same values and
    errors); line elements compute only the pixels the window needs
    (:func:`vision.morphology._line_hat_window`)."""
    if shape != "lines":
        return hat_response(patch, ksize_wh, polarity, shape)[rows, cols]
    from vision.morphology import _line_hat_window

    p = patch if patch.dtype == np.float32 else patch.astype(np.float32)
    return _line_hat_window(p, ksize_wh, polarity, rows, cols)


_GATE_PEAKS = 48


def _grey_gate(R: np.ndarray, crop: np.ndarray, tpl: np.ndarray, raw_min: float,
               exhaustive: bool = False) -> np.ndarray:
    """Apply the grey-level gate to a local-contrast score map (``raw_min``).

    A position whose grey-level NCC is below ``raw_min`` keeps the lower of its two scores
    (below the gate, so below any sensible threshold: a search where nothing passes reports
    "below threshold" with a meaningful γmax rather than no score). Only the best peaks
    decide the outcome, so the grey-level NCC is computed position by position, best local-
    contrast score first, until one passes (the result is then the same as gating the whole
    map: every position that scores higher has been checked); after ``_GATE_PEAKS``
    rejections the whole grey-level map is computed instead. This saves the second full
    correlation of a stripe search, whose best position usually passes; the peak and the
    3×3 neighbourhood of its sub-pixel fit are those of the fully gated map. ``exhaustive``
    gates every position (several peaks are wanted: :func:`match_candidates`).
    """
    R = np.array(R, copy=True)
    work = np.where(np.isfinite(R), R, -np.inf).astype(np.float32)
    th, tw = tpl.shape
    for _ in range(0 if exhaustive else _GATE_PEAKS):
        k = int(np.argmax(work))
        y, x = divmod(k, work.shape[1])
        if not np.isfinite(work[y, x]):
            return R
        raw = float(cv2.matchTemplate(crop[y: y + th, x: x + tw], tpl,
                                      cv2.TM_CCOEFF_NORMED)[0, 0])
        if not np.isfinite(raw) or raw > 1.0 + 1e-4:
            raw = -1.0
        if raw >= raw_min:
            # Gate the sub-pixel fit's neighbourhood too, so that the peak and its fit are
            # exactly those of the fully gated map.
            for yy in range(max(y - 1, 0), min(y + 2, R.shape[0])):
                for xx in range(max(x - 1, 0), min(x + 2, R.shape[1])):
                    if (yy, xx) != (y, x) and np.isfinite(R[yy, xx]):
                        r = float(cv2.matchTemplate(crop[yy: yy + th, xx: xx + tw], tpl,
                                                    cv2.TM_CCOEFF_NORMED)[0, 0])
                        if not (np.isfinite(r) and r <= 1.0 + 1e-4):
                            r = -1.0
                        if r < raw_min:
                            R[yy, xx] = min(float(R[yy, xx]), r)
            return R
        R[y, x] = min(float(R[y, x]), raw)
        work[y, x] = -np.inf
    Rr = cv2.matchTemplate(crop, tpl, cv2.TM_CCOEFF_NORMED)
    Rr = np.where(np.isfinite(Rr), Rr, np.float32(-1.0))
    return np.where(Rr >= raw_min, R, np.minimum(R, Rr))


def _score_map(image, template, center_bounds, valid_mask, exclude, hat=None, raw_min=None,
               exhaustive_gate=False):
    """Compute the score map of a search, or return a failure reason."""
    if image.ndim != 2 or template.ndim != 2:
        raise ValueError("image and template must be 2-D grey arrays")
    H, W = image.shape
    th, tw = template.shape
    if th > H or tw > W or th < 1 or tw < 1:
        return "template_too_large"
    tpl = template if template.dtype == np.float32 else template.astype(np.float32)
    tpl_key = _content_key(tpl)  # once for every content-keyed cache of this search
    if _flat_template(tpl, tpl_key):
        return "flat_template"
    cu, cv_ = template_center(template.shape)

    # Feasible top-left positions: the template must lie inside the image.
    x_max_img, y_max_img = W - tw, H - th
    if center_bounds is None:
        x_lo, x_hi, y_lo, y_hi = 0, x_max_img, 0, y_max_img
    else:
        u_lo, u_hi, v_lo, v_hi = (float(b) for b in center_bounds)
        fin = math.isfinite
        if not (fin(u_lo) and fin(u_hi) and fin(v_lo) and fin(v_hi)):
            return "region_outside_image"
        if (u_hi < -0.5 or v_hi < -0.5 or u_lo > W - 0.5 or v_lo > H - 0.5 or u_lo > u_hi
                or v_lo > v_hi):
            return "region_outside_image"
        x_lo = max(math.ceil(u_lo - cu - 1e-9), 0)
        x_hi = min(math.floor(u_hi - cu + 1e-9), x_max_img)
        y_lo = max(math.ceil(v_lo - cv_ - 1e-9), 0)
        y_hi = min(math.floor(v_hi - cv_ + 1e-9), y_max_img)
        if x_lo > x_hi or y_lo > y_hi:
            return "region_at_border"
    # One extra position each side (for the sub-pixel fit), where the image allows.
    xa, xb = max(x_lo - 1, 0), min(x_hi + 1, x_max_img)
    ya, yb = max(y_lo - 1, 0), min(y_hi + 1, y_max_img)
    crop = image[ya : yb + th, xa : xb + tw]
    if crop.dtype != np.float32:
        crop = crop.astype(np.float32)
    if hat is not None:
        # Match local contrast instead of intensity: filter a crop padded by one structuring
        # element (so the filter is exact up to the crop's edge), template on its own.
        (kw, kh), pol, *shape = hat  # an optional third entry: the element's shape
        shape = shape[0] if shape else "rect"
        f_x0, f_y0 = max(xa - kw, 0), max(ya - kh, 0)
        f_x1, f_y1 = min(xb + tw + kw, W), min(yb + th + kh, H)
        raw_crop, raw_tpl = crop, tpl
        crop = _hat_window(image[f_y0:f_y1, f_x0:f_x1], (kw, kh), pol, shape,
                           slice(ya - f_y0, ya - f_y0 + crop.shape[0]),
                           slice(xa - f_x0, xa - f_x0 + crop.shape[1]))
        tpl, flat, tpl_key = _hat_template(tpl, (kw, kh), pol, shape, tpl_key)
        if flat:
            return "flat_template"
    R = cv2.matchTemplate(crop, tpl, cv2.TM_CCOEFF_NORMED)
    # Flat image patches make the NCC 0/0; OpenCV may return large or non-finite values there.
    ok = np.isfinite(R)
    ok &= R <= 1.0 + 1e-4
    if not ok.all():  # usually every score is fine: no copy then
        R = np.where(ok, R, np.float32(np.nan))
    if hat is not None and raw_min is not None:
        # Intensity gate: contrast blobs of the right shape whose grey-level pattern does not
        # resemble the template at all (inverted or unrelated, NCC below raw_min) are clutter.
        R = _grey_gate(R, raw_crop, raw_tpl, float(raw_min), exhaustive_gate)
    if valid_mask is not None:
        vm = valid_mask[ya : yb + th, xa : xb + tw]
        if not vm.all():
            # A position is valid iff its whole footprint is valid: erosion anchored top-left.
            ero = cv2.erode(vm.astype(np.uint8), np.ones((th, tw), np.uint8), anchor=(0, 0),
                            borderType=cv2.BORDER_CONSTANT, borderValue=0)
            R = np.where(ero[: R.shape[0], : R.shape[1]] > 0, R, np.float32(np.nan))
    if exclude:
        # Positions claimed by other targets in this frame (centre within their radius).
        xs = xa + np.arange(R.shape[1]) + cu
        ys = ya + np.arange(R.shape[0]) + cv_
        for eu, ev, er in exclude:
            near = ((xs[None, :] - eu) ** 2 + (ys[:, None] - ev) ** 2) <= er * er
            if near.any():
                R = np.where(near, np.float32(np.nan), R)
    return _ScoreMap(R, xa, ya, y_lo - ya, x_lo - xa, y_hi - y_lo + 1, x_hi - x_lo + 1,
                     x_max_img, y_max_img, cu, cv_, th * tw, crop, tpl, tpl_key)


def _peak_at(sm: _ScoreMap, ry: int, rx: int, subpixel: str, cov_scale: float,
             cov_floor_px: float, cov_min_score: float = -np.inf,
             score2: float = math.nan, uv2: tuple[float, float] = (math.nan, math.nan)
             ) -> MatchResult:
    """Refine the score-map position (ry, rx) into a MatchResult (``score2`` and its position
    ``uv2`` go into it)."""
    R = sm.R
    if 0 < ry < R.shape[0] - 1 and 0 < rx < R.shape[1] - 1:  # the usual, interior peak
        z9 = R[ry - 1 : ry + 2, rx - 1 : rx + 2].ravel().tolist()
    else:
        z = np.full((3, 3), np.nan)
        r_a, r_b = max(ry - 1, 0), min(ry + 2, R.shape[0])
        c_a, c_b = max(rx - 1, 0), min(rx + 2, R.shape[1])
        z[r_a - ry + 1 : r_b - ry + 1, c_a - rx + 1 : c_b - rx + 1] = R[r_a:r_b, c_a:c_b]
        z9 = z.ravel().tolist()
    # Python floats of the float32 scores: exactly the float64 values subpixel_peak reads.
    du, dv, huu, huv, hvv, eu, ev, z_peak = _subpixel9(z9, subpixel)
    hess = np.array([[huu, huv], [huv, hvv]])
    score = z9[4]  # R[ry, rx]
    x_best, y_best = sm.xa + rx, sm.ya + ry
    at_border = x_best in (0, sm.x_max) or y_best in (0, sm.y_max)
    uv_int = (x_best + sm.cu, y_best + sm.cv)
    uv = (uv_int[0] + du, uv_int[1] + dv)
    # The noise-to-signal ratio is read at the interpolated peak height: the integer sample
    # is lower by the sampling loss, which is not noise.
    th, tw = sm.tpl.shape
    if not score > cov_min_score:
        # The caller will reject this peak: skip the covariance (NaN), the costly part.
        cov = np.full((2, 2), np.nan)
    else:
        eta = _inflation(sm.crop[ry : ry + th, rx : rx + tw], sm.tpl, sm.tpl_key)
        # ncc_covariance(z_peak, hess, n_pix, extra, ...) without re-reading the arrays;
        # z_peak is a Python float, for which min/max clip exactly as np.clip does.
        g = min(max(z_peak, 1e-3), 1.0 - 1e-6)
        nsr = (1.0 - g * g) / (g * g * max(int(sm.n_pix), 1))
        cov = _ncc_cov(nsr, huu, huv, huv, hvv, (eu, ev), cov_scale * eta, cov_floor_px)
    return MatchResult(True, score, uv, uv_int, cov, hess, bool(at_border), sm.nr * sm.nc,
                       None, score2, uv2)


def grey_ncc_at(image: np.ndarray, template: np.ndarray, uv_int: tuple[float, float]) -> float:
    """Grey-level NCC (``TM_CCOEFF_NORMED``) of ``template`` centred at ``uv_int``.

    ``uv_int`` is a :attr:`MatchResult.uv_int` (the integer maximum's template centre,
    half-integer for even sizes). NaN when the footprint leaves the image or OpenCV's score
    is not finite (a flat patch scores 0, OpenCV's convention). The score
    :func:`_grey_gate` computes for ``raw_min``.
    """
    th, tw = template.shape
    x0 = int(round(float(uv_int[0]) - (tw - 1) / 2.0))
    y0 = int(round(float(uv_int[1]) - (th - 1) / 2.0))
    H, W = image.shape
    if not (0 <= x0 <= W - tw and 0 <= y0 <= H - th):
        return float("nan")
    patch = image[y0:y0 + th, x0:x0 + tw].astype(np.float32, copy=False)
    tpl = template if template.dtype == np.float32 else template.astype(np.float32)
    r = float(cv2.matchTemplate(patch, tpl, cv2.TM_CCOEFF_NORMED)[0, 0])
    return r if np.isfinite(r) and r <= 1.0 + 1e-4 else float("nan")


def match_template(
    image: np.ndarray,
    template: np.ndarray,
    center_bounds: tuple[float, float, float, float] | None = None,
    valid_mask: np.ndarray | None = None,
    subpixel: str = "gaussian",
    cov_scale: float = TM_COV_SCALE,
    cov_floor_px: float = 0.01,
    exclude: tuple[tuple[float, float, float], ...] = (),
    hat: tuple[tuple[int, int], str] | None = None,
    raw_min: float | None = None,
    cov_min_score: float = -np.inf,
    unique_radius_px: float | None = None,
) -> MatchResult:
    """Maximum of the zero-mean NCC (``cv2.TM_CCOEFF_NORMED``) over a search region.

    Parameters
    ----------
    image : ndarray, shape (H, W)
        Grey image (uint8, uint16 or float). Only the pixels the region needs are read.
    template : ndarray, shape (h, w)
        Grey template; its centre ``((w-1)/2, (h-1)/2)`` is the reference point.
    center_bounds : (u_lo, u_hi, v_lo, v_hi), optional
        Inclusive bounds on the template-centre position, px. ``None``: the whole image.
    valid_mask : ndarray of bool, shape (H, W), optional
        ``False`` marks pixels that must not be matched (burned-in text, the UAV's own
        structure): a position is searched only if the template footprint avoids them all.
    subpixel : {'gaussian', 'quadratic', 'none'}
    cov_scale, cov_floor_px : float
        See :func:`ncc_covariance`.
    exclude : sequence of (u, v, radius)
        Template-centre positions within ``radius`` px of ``(u, v)`` are not searched (pixels
        already claimed by another target in this frame).
    hat : ((kw, kh), polarity[, shape]), optional
        Match the local-contrast images (:func:`hat_response`) of image and template instead
        of their intensities (module docstring); None: intensities (the paper's eqs. 3, 5).
        ``shape`` ``'rect'`` (default) or ``'lines'`` (:func:`hat_response`).
    raw_min : float, optional
        With ``hat``: positions whose *intensity* NCC is below this are not candidates.
    cov_min_score : float
        The covariance is computed only when γmax exceeds this (the caller's threshold);
        otherwise ``cov_uv`` is NaN. Default: always.
    unique_radius_px : float, optional
        Also report ``score2``, the best score farther than this from the maximum, px
        (:func:`second_peak`), when γmax exceeds ``cov_min_score``. None: not computed.

    Returns
    -------
    MatchResult
    """
    if subpixel not in SUBPIXEL_METHODS:
        raise ValueError(f"subpixel: {subpixel!r} not in {SUBPIXEL_METHODS}")
    sm = _score_map(image, template, center_bounds, valid_mask, exclude, hat, raw_min)
    if isinstance(sm, str):
        return _fail(sm)
    core = sm.R[sm.r0 : sm.r0 + sm.nr, sm.c0 : sm.c0 + sm.nc]
    # The scores are finite or NaN (_score_map), so the NaN-ignoring maximum is NaN only when
    # no score is finite, and its first occurrence is np.nanargmax's answer: two cheap calls
    # instead of np.isfinite(core).any() and np.nanargmax's copy.
    best = float(np.fmax.reduce(core, axis=None))
    if best != best:
        return _fail("masked" if (valid_mask is not None or exclude) else "no_finite_score",
                     int(core.size))
    iy, ix = divmod(int((core == best).argmax()), core.shape[1])
    score2, uv2 = math.nan, (math.nan, math.nan)
    if unique_radius_px is not None and best > cov_min_score:
        # Only a peak the caller may accept needs its rival (as for the covariance).
        score2, rc2 = second_peak(core, (iy, ix), unique_radius_px, return_position=True)
        if rc2 is not None:
            uv2 = (float(sm.xa + sm.c0 + rc2[1] + sm.cu), float(sm.ya + sm.r0 + rc2[0] + sm.cv))
    return _peak_at(sm, iy + sm.r0, ix + sm.c0, subpixel, cov_scale, cov_floor_px,
                    cov_min_score, score2, uv2)


_OFFSETS_SQ: dict = {}
_OFFSETS_MAX = 64  # radii (px) with a cached offset table; larger ones build their block


def _offsets_sq(k: int) -> np.ndarray:
    """``dy² + dx²`` for ``dy, dx`` in ``[-k, k]``, shape (2k+1, 2k+1), read-only, cached."""
    hit = _OFFSETS_SQ.get(k)
    if hit is None:
        d = np.arange(-k, k + 1)
        hit = d[:, None] ** 2 + d**2
        hit.setflags(write=False)
        _OFFSETS_SQ[k] = hit  # k <= _OFFSETS_MAX: a bounded cache
    return hit


def second_peak(scores: np.ndarray, peak_rc: tuple[int, int], radius_px: float,
                return_position: bool = False):
    """Highest finite score farther than ``radius_px`` from ``peak_rc`` (NaN if none).

    Parameters
    ----------
    scores : ndarray, shape (nr, nc)
        Score map (NaN = not searched), one entry per pixel position.
    peak_rc : (row, col)
        Position of the maximum in ``scores``.
    radius_px : float
        Radius of the main lobe excluded around the maximum, px (≥ 0).
    return_position : bool
        Also return its ``(row, col)`` in ``scores`` (None when there is none).

    Returns
    -------
    float, or (float, (int, int) or None) with ``return_position``
        The strongest other peak: a second object that the template fits about as well, or,
        for a template dominated by an edge (the horizon, a cloud border), the ridge it slides
        along. The main lobe of a compact target is about as wide as the target, so
        ``radius_px`` of one target size leaves only other objects.
    """
    if not np.isfinite(radius_px) or radius_px < 0:
        raise ValueError(f"radius_px: {radius_px} must be finite and >= 0")
    r0, c0 = int(peak_rc[0]), int(peak_rc[1])
    # Blank the main lobe in a copy (only its bounding block is touched), then one max.
    work = np.where(np.isfinite(scores), scores, -np.inf)
    k = math.floor(radius_px)
    ra, rb = max(r0 - k, 0), min(r0 + k + 1, scores.shape[0])
    ca, cb = max(c0 - k, 0), min(c0 + k + 1, scores.shape[1])
    if k <= _OFFSETS_MAX and 0 <= r0 < scores.shape[0] and 0 <= c0 < scores.shape[1]:
        # Squared distances of the block from the peak: a cut of the (2k+1)² table of integer
        # offsets (the same integers as (yy - r0)² + (xx - c0)², without building them).
        d2 = _offsets_sq(k)[ra - r0 + k : rb - r0 + k, ca - c0 + k : cb - c0 + k]
    else:
        yy, xx = np.ogrid[ra:rb, ca:cb]
        d2 = (yy - r0) ** 2 + (xx - c0) ** 2
    work[ra:rb, ca:cb][d2 <= radius_px * radius_px] = -np.inf
    if not return_position:
        best = float(work.max()) if work.size else -np.inf
        return best if math.isfinite(best) else float("nan")
    if not work.size:
        return float("nan"), None
    k2 = int(work.argmax())
    best = float(work.flat[k2])
    if not math.isfinite(best):
        return float("nan"), None
    return best, divmod(k2, work.shape[1])


def match_candidates(
    image: np.ndarray,
    template: np.ndarray,
    center_bounds: tuple[float, float, float, float] | None = None,
    valid_mask: np.ndarray | None = None,
    max_candidates: int = 5,
    min_score: float = 0.0,
    suppress_px: float | None = None,
    subpixel: str = "gaussian",
    cov_scale: float = TM_COV_SCALE,
    cov_floor_px: float = 0.01,
    exclude: tuple[tuple[float, float, float], ...] = (),
    hat: tuple[tuple[int, int], str] | None = None,
    raw_min: float | None = None,
) -> tuple[MatchResult, list[MatchResult]]:
    """The best match and up to ``max_candidates`` distinct peaks above ``min_score``.

    Peaks are taken in decreasing score; after each one the positions within ``suppress_px``
    (default: the template's larger side) are suppressed, so each candidate is a different
    object. Used to associate several similar targets in one detection stripe. ``hat`` and
    ``raw_min`` as in :func:`match_template`.

    Returns
    -------
    best : MatchResult
        As :func:`match_template` would return (also when below ``min_score``).
    candidates : list of MatchResult
        Sorted by decreasing score, all ``> min_score``.
    """
    if subpixel not in SUBPIXEL_METHODS:
        raise ValueError(f"subpixel: {subpixel!r} not in {SUBPIXEL_METHODS}")
    sm = _score_map(image, template, center_bounds, valid_mask, exclude, hat, raw_min, True)
    if isinstance(sm, str):
        return _fail(sm), []
    core = sm.R[sm.r0 : sm.r0 + sm.nr, sm.c0 : sm.c0 + sm.nc].copy()
    if not np.isfinite(core).any():
        return _fail("masked" if (valid_mask is not None or exclude) else "no_finite_score",
                     int(core.size)), []
    rad = float(max(template.shape)) if suppress_px is None else float(suppress_px)
    yy, xx = np.indices(core.shape)
    out: list[MatchResult] = []
    best = None
    while len(out) < max_candidates:
        if not np.isfinite(core).any():
            break
        iy, ix = divmod(int(np.nanargmax(core)), core.shape[1])
        m = _peak_at(sm, iy + sm.r0, ix + sm.c0, subpixel, cov_scale, cov_floor_px)
        if best is None:
            best = m
        if not m.score > min_score:
            break
        out.append(m)
        core[(yy - iy) ** 2 + (xx - ix) ** 2 <= rad * rad] = np.nan
    return best, out
