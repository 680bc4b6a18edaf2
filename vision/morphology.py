"""Morphological filtering (the paper's Section 4.2.2), both polarities, sub-pixel centroid.

Steps (paper, with our choices in brackets):

1. Bottom-hat ``closing(I) - I`` for a target darker than its surroundings, top-hat
   ``I - opening(I)`` for a brighter one (``cv2.morphologyEx`` with ``MORPH_BLACKHAT`` /
   ``MORPH_TOPHAT``), with a rectangular all-ones structuring element scaled to the target's
   expected size in pixels from the range hint [``se_scale`` × that size, odd, at least 3×3:
   the element must not fit inside the target for the closing to remove it].
   Polarity ``'auto'`` takes it from the template (centre darker or brighter than its border)
   and, when the template is ambiguous or absent, runs both and keeps the one with the stronger
   normalised response.
2. Binarisation at ``τ_bin = μ_BH + n_BH σ_BH`` (eq. 6). [``stats='robust'``: μ and σ are
   the median and 1.4826·MAD of the filtered window, because the plain mean and standard
   deviation include the target itself: a target covering a fraction p of the window inflates
   σ to about ``C·sqrt(p)`` (C its contrast), and for n_BH = 6 any target covering more than
   ~3 % of the analysed window sits below its own threshold: measured on synthetic frames, a
   15×10 px target (53 m, the paper's nearest) is lost in 3 of 10 noise realisations and a
   19×13 px one (42 m) always. ``stats='plain'`` is eq. (6) literally.]
3. Distance transform and 8-connected labelling: foreground fragments closer than
   ``merge_px`` (distance transform of the background) are merged into one candidate, then
   ``cv2.connectedComponentsWithStats`` separates candidates; candidates smaller than the
   minimum size (or larger than a maximum: a horizon edge, a building) are discarded.
   [Beyond the paper: with ``min_snr`` a candidate also needs its strongest response at
   ``min_snr`` σ above the background. On the simulated flights every wrong single
   candidate (clutter taken for the target when the target itself stayed below the
   threshold) peaked below 13.5 σ, 95 % of the right ones above 11 σ. With ``split_frac``
   a candidate too large is not discarded outright when its peak passes ``min_snr``: it is
   cut again at ``μ + split_frac·(peak − μ)`` inside its own pixels and the parts are
   judged by the same rules (a target merged with a cloud edge's fringe into one large
   blob; dropping it left clutter elsewhere in the window as the "only" candidate).]
4. Exactly one candidate → its centroid [intensity-weighted by the filter response above the
   background level, sub-pixel] is the target position; none → ``'mf_none'``; several →
   ``'mf_ambiguous'``. [The centroid is refined on a box of fixed size around it; when the
   candidate's strongest pixel lies outside that box, the box starts at that pixel instead:
   the candidate is then a target merged with a clutter fringe, whose centroid lies between
   the two. A part cut out of a too-large candidate is refined on its own pixels above the
   cut.]

Covariance (beyond the paper): the weighted centroid ``c = Σ wᵢxᵢ / Σ wᵢ`` moves by
``(xᵢ - c)/W`` per unit of noise on ``wᵢ``, so with white noise σₙ on the filtered image
``cov = k σₙ² Σ (xᵢ-c)(xᵢ-c)ᵀ / W² + floor²·I`` (σₙ estimated robustly from the raw window
with Immerkær's Laplacian-difference operator; k calibrated on synthetic frames in
``tests/vision/test_morphology.py``; the floor covers segmentation effects).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import cv2
import numpy as np

__all__ = [
    "ATTACH_MIN_REACH_PX",
    "ATTACH_RING_PX",
    "MF_COV_SCALE",
    "POLARITIES",
    "BlobResult",
    "HAT_SHAPES",
    "hat_filter",
    "is_attached",
    "line_hat_filter",
    "morphological_detect",
    "noise_sigma",
    "structuring_element_size",
    "template_polarity",
]

POLARITIES = ("auto", "dark", "bright", "both")
#: Structuring elements of the hat filters: one rectangle (the paper) or lines (line_hat_filter).
HAT_SHAPES = ("rect", "lines")

#: Calibrated scale k of the centroid covariance (module docstring; test_morphology.py).
MF_COV_SCALE = 1.2

_LAPLACE_DIFF = np.array([[1, -2, 1], [-2, 4, -2], [1, -2, 1]], np.float32)
_NAN2 = (float("nan"), float("nan"))


@dataclass(frozen=True)
class BlobResult:
    """Outcome of the morphological search.

    Attributes
    ----------
    ok : bool
        Exactly one candidate was found and accepted.
    uv : tuple of float
        Sub-pixel centroid of the candidate, px (image coordinates); NaN if not ``ok``.
    cov_uv : ndarray, shape (2, 2)
        Covariance of ``uv``, px².
    n_candidates : int
        Candidates of the chosen polarity after the size test.
    polarity : str
        ``'dark'`` or ``'bright'`` (the one used), ``''`` if none could be run.
    area_px : int
        Foreground pixels of the accepted candidate (0 if none).
    snr : float
        Peak filter response of the accepted candidate above μ, in units of σ.
    threshold : float
        τ_bin used (grey levels).
    reason : str or None
        ``'mf_none'``, ``'mf_ambiguous'``, ``'target_at_border'`` (the single candidate touches
        the image edge, so its centroid is biased), ``'region_outside_image'``, ``'masked'``.
    candidates_uv : tuple of (u, v)
        With ``'mf_ambiguous'``: the candidates' weighted centroids, px (before the
        refinement), so that a caller can pick one by another cue and search again with
        ``prefer_uv``; empty otherwise.
    candidates_snr : tuple of float
        With ``'mf_ambiguous'``: each candidate's peak response above μ in units of σ (as
        ``snr``), in the order of ``candidates_uv``; empty otherwise.
    near : bool
        The candidate was accepted by the ``near_uv`` rule: below ``min_snr``, or the only one
        near the prediction among several.
    """

    ok: bool
    uv: tuple[float, float]
    cov_uv: np.ndarray
    n_candidates: int
    polarity: str
    area_px: int
    snr: float
    threshold: float
    reason: str | None = None
    candidates_uv: tuple = ()
    candidates_snr: tuple = ()
    near: bool = False


def _fail(reason: str, polarity: str = "", n: int = 0, thr: float = float("nan")) -> BlobResult:
    return BlobResult(False, _NAN2, np.full((2, 2), np.nan), n, polarity, 0, float("nan"), thr,
                      reason)


def structuring_element_size(
    expected_wh_px: tuple[float, float], se_scale: float = 1.5
) -> tuple[int, int]:
    """Rectangular all-ones structuring element for a target of the given size.

    Parameters
    ----------
    expected_wh_px : (w, h)
        Expected target extent in the image, px (from the range hint).
    se_scale : float
        Element size relative to the target.

    Returns
    -------
    (kw, kh) : odd ints, at least 3
    """
    out = []
    for s in expected_wh_px:
        if type(s) is float:  # the tracker's sizes: math on the float costs less than numpy
            if not (math.isfinite(s) and s > 0):
                raise ValueError(f"expected_wh_px: {expected_wh_px} must be positive and finite")
            k = max(3, math.ceil(se_scale * s))
        else:
            if not np.isfinite(s) or s <= 0:
                raise ValueError(f"expected_wh_px: {expected_wh_px} must be positive and finite")
            k = max(3, int(np.ceil(se_scale * s)))
        out.append(k + 1 - k % 2)
    return out[0], out[1]


def hat_filter(patch: np.ndarray, ksize_wh: tuple[int, int], polarity: str,
               shape: str = "rect") -> np.ndarray:
    """Bottom-hat (``'dark'``) or top-hat (``'bright'``) of a grey patch.

    Parameters
    ----------
    patch : ndarray, shape (h, w), float32 or uint8
    ksize_wh : (kw, kh)
        Structuring element size, px.
    polarity : {'dark', 'bright'}
    shape : {'rect', 'lines'}
        ``'rect'``: one ``kw × kh`` rectangle (the paper); ``'lines'``:
        :func:`line_hat_filter`.

    Returns
    -------
    ndarray, same shape and dtype, non-negative: the target's contrast where it is.
    """
    if shape == "lines":
        return line_hat_filter(patch, ksize_wh, polarity)
    if shape != "rect":
        raise ValueError(f"shape: {shape!r} not in {HAT_SHAPES}")
    se = cv2.getStructuringElement(cv2.MORPH_RECT, (int(ksize_wh[0]), int(ksize_wh[1])))
    if polarity == "dark":
        op = cv2.MORPH_BLACKHAT
    elif polarity == "bright":
        op = cv2.MORPH_TOPHAT
    else:
        raise ValueError(f"polarity: {polarity!r} must be 'dark' or 'bright'")
    # BORDER_REPLICATE: a target near the crop edge is not filled by a synthetic border.
    return cv2.morphologyEx(patch, op, se, borderType=cv2.BORDER_REPLICATE)


def line_hat_filter(patch: np.ndarray, ksize_wh: tuple[int, int], polarity: str) -> np.ndarray:
    """Hat filter whose background is the union of openings by a horizontal and a vertical line.

    ``'bright'``: ``I − max(open_h(I), open_v(I))`` with lines of ``kw × 1`` and ``1 × kh`` px;
    ``'dark'``: the same on ``−I`` (``min(close_h, close_v) − I``). A structure counts as
    background when it holds a line longer than the target in *either* direction, so besides
    flat sky (the rectangle's background) it removes thin elongated clutter narrower than the
    element: a pole, a mast, a tower strut, a wire, the rim of a tree line or a cloud edge.
    With one ``kw × kh`` rectangle such a structure does not hold the rectangle and stays in
    the top-hat at full contrast, next to or under the target (measured on a thermal-IR
    sequence where the target crosses a bright pole: the rectangle's top-hat keeps the pole
    and the target's template scores 0.1–0.5 there, the lines' shows the target alone). A
    compact target of at most ``kw × kh`` holds neither line and keeps its contrast; a target
    *on* such a structure keeps its contrast over the structure.

    Parameters
    ----------
    patch : ndarray, shape (h, w), float32 or uint8
    ksize_wh : (kw, kh)
        Line lengths, px (the rectangle's sides: ``se_scale`` × the expected target size).
    polarity : {'dark', 'bright'}

    Returns
    -------
    ndarray, shape (h, w), same dtype, non-negative.
    """
    h_line, v_line = _line_kernels(int(ksize_wh[0]), int(ksize_wh[1]))
    b = cv2.BORDER_REPLICATE
    if polarity == "bright":
        bg = np.maximum(cv2.morphologyEx(patch, cv2.MORPH_OPEN, h_line, borderType=b),
                        cv2.morphologyEx(patch, cv2.MORPH_OPEN, v_line, borderType=b))
        return cv2.subtract(patch, bg)
    if polarity == "dark":
        bg = np.minimum(cv2.morphologyEx(patch, cv2.MORPH_CLOSE, h_line, borderType=b),
                        cv2.morphologyEx(patch, cv2.MORPH_CLOSE, v_line, borderType=b))
        return cv2.subtract(bg, patch)
    raise ValueError(f"polarity: {polarity!r} must be 'dark' or 'bright'")


_LINE_KERNELS: dict = {}


def _line_kernels(kw: int, kh: int) -> tuple[np.ndarray, np.ndarray]:
    """The ``1 × kw`` and ``kh × 1`` all-ones elements of :func:`line_hat_filter` (cached)."""
    hit = _LINE_KERNELS.get((kw, kh))
    if hit is None:
        if len(_LINE_KERNELS) >= 64:  # sizes follow the range: a few dozen at most
            _LINE_KERNELS.clear()
        hit = _LINE_KERNELS[(kw, kh)] = (np.ones((1, max(kw, 1)), np.uint8),
                                         np.ones((max(kh, 1), 1), np.uint8))
    return hit


def _line_hat_window(patch: np.ndarray, ksize_wh: tuple[int, int], polarity: str,
                     rows: slice, cols: slice) -> np.ndarray:
    """``line_hat_filter(patch, ksize_wh, polarity)[rows, cols]``, computed on fewer pixels.

    The horizontal line's opening (closing) of a pixel reads only its own row, the vertical
    line's only its own column, and min/max round nothing. So the horizontal one runs on
    ``patch[rows, :]`` and the vertical one on ``patch[:, cols]``, each with the very border
    the full patch gives it: the result is bit-identical to cutting the full filter's output,
    at about half the work for a window padded by one element on each side (the tracker's
    search crops).

    Parameters
    ----------
    patch : ndarray, shape (h, w), float32 or uint8
    ksize_wh : (kw, kh)
    polarity : {'dark', 'bright'}
    rows, cols : slice
        The window of the output, in ``patch`` (steps of 1).

    Returns
    -------
    ndarray, the window's shape, same dtype, non-negative.
    """
    h_line, v_line = _line_kernels(int(ksize_wh[0]), int(ksize_wh[1]))
    b = cv2.BORDER_REPLICATE
    if polarity == "bright":
        op, pick = cv2.MORPH_OPEN, np.maximum
    elif polarity == "dark":
        op, pick = cv2.MORPH_CLOSE, np.minimum
    else:
        raise ValueError(f"polarity: {polarity!r} must be 'dark' or 'bright'")
    bg = pick(cv2.morphologyEx(patch[rows, :], op, h_line, borderType=b)[:, cols],
              cv2.morphologyEx(patch[:, cols], op, v_line, borderType=b)[rows, :])
    mid = patch[rows, cols]
    return cv2.subtract(mid, bg) if polarity == "bright" else cv2.subtract(bg, mid)


def _hat_filter_window(patch: np.ndarray, ksize_wh: tuple[int, int], polarity: str, shape: str,
                       rows: slice, cols: slice) -> np.ndarray:
    """``hat_filter(patch, ksize_wh, polarity, shape)[rows, cols]`` (the same errors); the
    line elements compute only what the window needs (:func:`_line_hat_window`)."""
    if shape == "lines":
        return _line_hat_window(patch, ksize_wh, polarity, rows, cols)
    return hat_filter(patch, ksize_wh, polarity, shape)[rows, cols]


def noise_sigma(patch: np.ndarray) -> float:
    """Robust white-noise standard deviation of a grey patch, grey levels.

    Immerkær's operator (second differences, zero on planes and linear gradients) has a
    response of standard deviation 6σ for white noise σ; the median of its absolute value
    makes the estimate insensitive to the few edge pixels of a small target.
    """
    if patch.shape[0] < 3 or patch.shape[1] < 3:
        return float("nan")
    r = cv2.filter2D(patch.astype(np.float32), -1, _LAPLACE_DIFF, borderType=cv2.BORDER_REFLECT)
    inner = r[1:-1, 1:-1]
    return float(1.4826 * np.median(np.abs(inner)) / 6.0)


_POLARITY_CACHE: dict = {}
_POLARITY_CACHE_SIZE = 64


def template_polarity(
    template: np.ndarray, min_contrast: float = 3.0, core_wh: tuple[float, float] | None = None
) -> str:
    """Polarity of the target in a template: ``'dark'``, ``'bright'`` or ``'both'`` (unclear).

    The mean of the central region (``core_wh`` px, default the inner half of each dimension)
    is compared with the median of the border ring (outer sixth); a difference of at least
    ``min_contrast`` grey levels decides.
    """
    t = np.asarray(template, dtype=np.float32)
    h, w = t.shape
    if h < 3 or w < 3:
        return "both"
    # The tracker asks for the polarity of the same template at every match until it is
    # renewed: cached by content (and the arguments), the answer being a function of them.
    # (min_contrast keyed with its type: a numpy float32 one compares in float32)
    key = (t.shape, t.tobytes(), type(min_contrast), float(min_contrast),
           None if core_wh is None else (float(core_wh[0]), float(core_wh[1])))
    hit = _POLARITY_CACHE.get(key)
    if hit is None:
        hit = _template_polarity(t, min_contrast, core_wh)
        if len(_POLARITY_CACHE) >= _POLARITY_CACHE_SIZE:
            _POLARITY_CACHE.pop(next(iter(_POLARITY_CACHE)))  # oldest first (insertion order)
        _POLARITY_CACHE[key] = hit
    return hit


def _template_polarity(t: np.ndarray, min_contrast: float, core_wh) -> str:
    """:func:`template_polarity` of a float32 array of at least 3 × 3 (uncached)."""
    h, w = t.shape
    cw, ch = (w / 2.0, h / 2.0) if core_wh is None else (float(core_wh[0]), float(core_wh[1]))
    cw, ch = min(max(cw, 1.0), w), min(max(ch, 1.0), h)
    cw0, ch0 = int(round((w - cw) / 2.0)), int(round((h - ch) / 2.0))
    centre = float(t[ch0 : h - ch0, cw0 : w - cw0].mean())
    bh, bw = max(1, h // 6), max(1, w // 6)
    ring = np.concatenate([t[:bh].ravel(), t[-bh:].ravel(), t[:, :bw].ravel(), t[:, -bw:].ravel()])
    d = centre - float(np.median(ring))
    if d <= -min_contrast:
        return "dark"
    if d >= min_contrast:
        return "bright"
    return "both"


def _correlation_inflation(F: np.ndarray, background: np.ndarray) -> float:
    """Variance inflation of a weighted centroid for a spatially correlated background.

    The centroid covariance assumes independent noise on every filtered pixel. Clutter left by
    the hat filter is correlated over several pixels, and a centroid's linear weights add it
    up coherently. With lag-1 autocorrelations ρ_u, ρ_v of the filtered background, a
    separable AR(1) field inflates the variance of such sums by
    ``(1+ρ_u)/(1−ρ_u) · (1+ρ_v)/(1−ρ_v)`` (1 for white noise); clipped to [1, 25].
    """
    Z = np.where(background, F, 0.0).astype(np.float64)
    m = background.astype(np.float64)
    var = float((Z * Z).sum())
    if var <= 0 or Z.shape[0] < 3 or Z.shape[1] < 3:
        return 1.0
    mu_n = m[:, 1:] * m[:, :-1]
    mv_n = m[1:, :] * m[:-1, :]
    n0 = float(m.sum())
    if mu_n.sum() < 10 or mv_n.sum() < 10:
        return 1.0
    rho_u = float((Z[:, 1:] * Z[:, :-1]).sum()) / var * n0 / float(mu_n.sum())
    rho_v = float((Z[1:, :] * Z[:-1, :]).sum()) / var * n0 / float(mv_n.sum())
    rho_u, rho_v = (float(np.clip(r, 0.0, 0.9)) for r in (rho_u, rho_v))
    f = (1 + rho_u) / (1 - rho_u) * (1 + rho_v) / (1 - rho_v)
    return float(np.clip(f, 1.0, 25.0))


def _stats(values: np.ndarray, stats: str, sigma_floor: float) -> tuple[float, float]:
    if stats == "robust":
        mu = float(np.median(values))
        sigma = 1.4826 * float(np.median(np.abs(values - mu)))
    elif stats == "plain":
        mu, sigma = float(values.mean()), float(values.std())
    else:
        raise ValueError(f"stats: {stats!r} must be 'robust' or 'plain'")
    return mu, max(sigma, sigma_floor)


def _split_oversize(F: np.ndarray, fg: np.ndarray, labels: np.ndarray, st: np.ndarray,
                    counts: np.ndarray, n_lab: int, max_area: float, mu: float, sigma: float,
                    min_snr: float, split_frac: float, merge_px: float):
    """Cut every too-large merged blob again at a fraction of its own peak.

    The parts get new labels (``n_lab`` upwards; the blob's other pixels keep its label,
    returned in the set of split labels so the caller skips them); ``st`` and ``counts`` are
    extended to match, and ``cuts`` maps each new label to its cut level (its centroid is
    refined on the pixels above it: the fringe next to it must not pull it). Returns
    ``(n_lab, labels, st, counts, split, cuts)``.
    """
    split, cuts = set(), {}
    over = [lab for lab in range(1, n_lab) if counts[lab] > max_area]
    if not over:
        return n_lab, labels, st, counts, split, cuts
    rows, extra = [st], []
    for lab in over:
        sel = labels == lab
        peak = float(F[sel & fg].max())
        if min_snr > 0 and (peak - mu) / sigma < min_snr:
            continue  # the candidate rules would refuse every part of it
        split.add(lab)
        cut = mu + split_frac * (peak - mu)
        core = sel & (cut < F)
        c8 = core.astype(np.uint8)
        if merge_px > 0:
            dist = cv2.distanceTransform(np.uint8(1) - c8, cv2.DIST_L2, 3)
            c8 = ((dist <= merge_px) & sel).astype(np.uint8)
        n2, lab2, st2, _ = cv2.connectedComponentsWithStats(c8, connectivity=8)
        for k in range(1, n2):
            part = lab2 == k
            labels[part] = n_lab
            rows.append(st2[k : k + 1])
            extra.append(int(np.count_nonzero(part & core)))  # its pixels above the cut
            cuts[n_lab] = cut
            n_lab += 1
    if extra:
        st = np.concatenate(rows, axis=0)
        counts = np.concatenate([counts, np.asarray(extra, dtype=counts.dtype)])
    return n_lab, labels, st, counts, split, cuts


def morphological_detect(
    image: np.ndarray,
    center_bounds: tuple[float, float, float, float],
    expected_wh_px: tuple[float, float],
    *,
    n_bh: float = 6.0,
    polarity: str = "auto",
    template: np.ndarray | None = None,
    stats: str = "robust",
    se_scale: float = 1.5,
    merge_px: float = 1.5,
    min_blob_px: int = 4,
    min_blob_frac: float = 0.1,
    max_blob_frac: float = 4.0,
    sigma_floor: float = 1.0,
    valid_mask: np.ndarray | None = None,
    cov_scale: float = MF_COV_SCALE,
    cov_floor_px: float = 0.07,
    exclude: tuple[tuple[float, float, float], ...] = (),
    min_snr: float = 0.0,
    hat_shape: str = "rect",
    prefer_uv: tuple[float, float] | None = None,
    prefer_px: float = 0.0,
    split_frac: float = 0.0,
    near_uv: tuple[float, float] | None = None,
    near_px: float = 0.0,
    near_snr: float = 0.0,
) -> BlobResult:
    """Search one target by morphological filtering inside a window.

    Parameters
    ----------
    image : ndarray, shape (H, W)
        Grey image.
    center_bounds : (u_lo, u_hi, v_lo, v_hi)
        Window of admissible target-centre positions, px (the TM-inside window).
    expected_wh_px : (w, h)
        Expected target size, px (range-scaled); sets the structuring element and size limits.
    n_bh : float
        Binarisation factor n_BH of eq. (6).
    polarity : {'auto', 'dark', 'bright', 'both'}
        ``'auto'``: from ``template`` if it is clear, else ``'both'``; ``'both'``: run the two
        filters, keep the polarity whose strongest response (in σ units) is larger.
    template : ndarray, optional
        Current template, for the automatic polarity.
    stats : {'robust', 'plain'}
        How μ_BH and σ_BH of eq. (6) are estimated (module docstring).
    se_scale, merge_px, min_blob_px, min_blob_frac, max_blob_frac : float
        Structuring-element scale; distance below which fragments merge, px; minimum size
        ``max(min_blob_px, min_blob_frac·w·h)`` and maximum size ``max_blob_frac·w·h`` of a
        candidate, px.
    sigma_floor : float
        Lower bound of σ_BH, grey levels (a noise-free synthetic window has MAD 0).
    valid_mask : ndarray of bool, shape (H, W), optional
        ``False`` marks pixels to ignore (burned-in text).
    cov_scale, cov_floor_px : float
        Covariance calibration and floor (module docstring).
    exclude : sequence of (u, v, radius)
        Candidates whose centroid lies within ``radius`` px of ``(u, v)`` are ignored (another
        target claimed them in this frame).
    min_snr : float
        A candidate's strongest response must exceed ``μ + min_snr·σ`` (beyond eq. 6, which
        only thresholds single pixels at ``n_BH σ``): a blob that barely clears the per-pixel
        threshold is clutter or noise more often than a target (module docstring). 0: off.
    prefer_uv : (u, v), optional
        With several candidates, the one whose centroid lies within ``prefer_px`` of this
        point is accepted when it is the only such one (beyond the paper: an independent cue,
        e.g. the TM-inside peak that missed its threshold, resolves the ambiguity); None or
        ``prefer_px`` 0: several candidates are ``'mf_ambiguous'`` (paper).
    prefer_px : float
        Agreement radius for ``prefer_uv``, px.
    hat_shape : {'rect', 'lines'}
        Structuring element of step 1 (:func:`hat_filter`); ``'lines'`` also removes thin
        elongated clutter (:func:`line_hat_filter`).
    split_frac : float
        A merged blob larger than the maximum size whose peak passes ``min_snr`` is cut again
        at ``μ + split_frac·(peak − μ)`` inside its own pixels, and the parts that then pass
        the candidate rules are candidates (beyond the paper; 0: off, such a blob is
        dropped). A target next to a cloud edge on a flat sky merges with the edge's fringe
        at the eq. (6) threshold into one blob too large to be a target; dropping it left the
        clutter elsewhere in the window as the "only" candidate (docs/vision.md §8.0.9).

    near_uv : (u, v), optional
        A precise prediction (beyond the paper: the tracking prediction corrected by the
        background's registration): a candidate whose centroid lies within ``near_px`` of it
        needs only ``near_snr`` (instead of ``min_snr``), and when exactly one candidate lies
        there it is accepted whatever lies farther away. None or ``near_px`` 0: off.
    near_px, near_snr : float
        Radius, px, and the lower SNR bar inside it, σ.

    Returns
    -------
    BlobResult
    """
    if polarity not in POLARITIES:
        raise ValueError(f"polarity: {polarity!r} not in {POLARITIES}")
    H, W = image.shape[:2]
    u_lo, u_hi, v_lo, v_hi = (float(b) for b in center_bounds)
    if not all(np.isfinite((u_lo, u_hi, v_lo, v_hi))):
        return _fail("region_outside_image")
    ew, eh = float(expected_wh_px[0]), float(expected_wh_px[1])
    kw, kh = structuring_element_size((ew, eh), se_scale)
    # Analysed pixels: every pixel of a target whose centre is in the window ...
    a_u0 = int(np.floor(u_lo - 0.5 * ew))
    a_u1 = int(np.ceil(u_hi + 0.5 * ew))
    a_v0 = int(np.floor(v_lo - 0.5 * eh))
    a_v1 = int(np.ceil(v_hi + 0.5 * eh))
    a_u0, a_v0 = max(a_u0, 0), max(a_v0, 0)
    a_u1, a_v1 = min(a_u1, W - 1), min(a_v1, H - 1)
    if a_u1 - a_u0 < 2 or a_v1 - a_v0 < 2:
        return _fail("region_outside_image")
    # ... and around them a margin of one structuring element, so the filter is exact there.
    f_u0, f_v0 = max(a_u0 - kw, 0), max(a_v0 - kh, 0)
    f_u1, f_v1 = min(a_u1 + kw, W - 1), min(a_v1 + kh, H - 1)
    crop = image[f_v0 : f_v1 + 1, f_u0 : f_u1 + 1]
    if crop.dtype != np.float32:
        crop = crop.astype(np.float32)
    ou, ov = a_u0 - f_u0, a_v0 - f_v0  # analysed region inside the crop
    ah, aw = a_v1 - a_v0 + 1, a_u1 - a_u0 + 1
    valid = None
    if valid_mask is not None:
        vm = valid_mask[f_v0 : f_v1 + 1, f_u0 : f_u1 + 1]
        if not vm.all():
            # Pixels within one element of masked ones see the mask's edges: drop them too.
            inv = cv2.dilate((~vm).astype(np.uint8), np.ones((kh, kw), np.uint8))
            valid = inv[ov : ov + ah, ou : ou + aw] == 0
            if not valid.any():
                return _fail("masked")

    pol = polarity
    if pol == "auto":
        pol = template_polarity(template) if template is not None else "both"
    tried = ["dark", "bright"] if pol == "both" else [pol]

    best = None
    for p in tried:
        F = _hat_filter_window(crop, (kw, kh), p, hat_shape, slice(ov, ov + ah),
                               slice(ou, ou + aw))
        vals = F[valid] if valid is not None else F.ravel()
        mu, sigma = _stats(vals, stats, sigma_floor)
        thr = mu + n_bh * sigma
        fg = thr < F
        if valid is not None:
            fg &= valid
        peak = float(F[fg].max()) if fg.any() else float(F.max())
        snr = (peak - mu) / sigma
        if best is None or snr > best[0]:
            best = (snr, p, F, fg, mu, sigma, thr)
    snr, pol_used, F, fg, mu, sigma, thr = best
    if not fg.any():
        return _fail("mf_none", pol_used, 0, thr)

    # Merge fragments closer than merge_px: threshold the distance to the nearest foreground.
    fg8 = fg.astype(np.uint8)
    if merge_px > 0:
        dist = cv2.distanceTransform(np.uint8(1) - fg8, cv2.DIST_L2, 3)
        merged = (dist <= merge_px).astype(np.uint8)
    else:
        merged = fg8
    n_lab, labels, st, _ = cv2.connectedComponentsWithStats(merged, connectivity=8)
    area_ref = ew * eh
    min_area = max(float(min_blob_px), min_blob_frac * area_ref)
    max_area = max(max_blob_frac * area_ref, min_area + 1)
    # Foreground pixels per merged label (the dilation ring is not evidence).
    counts = np.bincount(labels[fg], minlength=n_lab)
    split, cuts = set(), {}
    if split_frac > 0:
        n_lab, labels, st, counts, split, cuts = _split_oversize(
            F, fg, labels, st, counts, n_lab, max_area, mu, sigma, min_snr, split_frac,
            merge_px)
    # Weighted centroids of every label, in one pass: weights = response above the background.
    wmap = np.maximum(F - mu, 0.0)
    if valid is not None:
        wmap = np.where(valid, wmap, 0.0)
    lab_flat = labels.ravel()
    wsum = np.bincount(lab_flat, weights=wmap.ravel(), minlength=n_lab)
    yy, xx = np.indices(labels.shape)
    wx = np.bincount(lab_flat, weights=(wmap * xx).ravel(), minlength=n_lab)
    wy = np.bincount(lab_flat, weights=(wmap * yy).ravel(), minlength=n_lab)
    peaks = np.zeros(n_lab)
    np.maximum.at(peaks, labels[fg], F[fg])
    cands = []
    use_near = near_uv is not None and near_px > 0
    n_near = 0
    for lab in range(1, n_lab):
        if not (min_area <= counts[lab] <= max_area) or wsum[lab] <= 0 or lab in split:
            continue
        cu_l = wx[lab] / wsum[lab] + a_u0
        cv_l = wy[lab] / wsum[lab] + a_v0
        is_near = use_near and ((cu_l - near_uv[0]) ** 2 + (cv_l - near_uv[1]) ** 2
                                <= near_px * near_px)
        bar = near_snr if is_near else min_snr
        if bar > 0 and (peaks[lab] - mu) / sigma < bar:
            continue
        if not (u_lo - 0.5 <= cu_l <= u_hi + 0.5 and v_lo - 0.5 <= cv_l <= v_hi + 0.5):
            continue
        if any((cu_l - eu) ** 2 + (cv_l - ev) ** 2 <= er * er for eu, ev, er in exclude):
            continue
        cands.append((lab, cu_l, cv_l))
        n_near += is_near
    if not cands:
        return _fail("mf_none", pol_used, 0, thr)
    by_near = False
    if len(cands) > 1 and n_near == 1:
        # One candidate where a precise prediction puts the target: it is the target.
        cands = [c for c in cands
                 if (c[1] - near_uv[0]) ** 2 + (c[2] - near_uv[1]) ** 2 <= near_px * near_px]
        by_near = True
    if len(cands) > 1 and prefer_uv is not None and prefer_px > 0:
        # Several blobs, but an independent cue (the TM-inside peak, below its threshold)
        # points at one of them: keep the candidates that agree with it.
        near = [c for c in cands
                if (c[1] - prefer_uv[0]) ** 2 + (c[2] - prefer_uv[1]) ** 2 <= prefer_px**2]
        if len(near) == 1:
            cands = near
    if len(cands) > 1:
        return replace(_fail("mf_ambiguous", pol_used, len(cands), thr),
                       candidates_uv=tuple((float(c[1]), float(c[2])) for c in cands),
                       candidates_snr=tuple(float((peaks[c[0]] - mu) / sigma) for c in cands))
    lab, cu_l, cv_l = cands[0]
    x0, y0, bw, bh_ = st[lab, 0], st[lab, 1], st[lab, 2], st[lab, 3]
    if (x0 + a_u0 <= 0 or y0 + a_v0 <= 0 or x0 + a_u0 + bw - 1 >= W - 1
            or y0 + a_v0 + bh_ - 1 >= H - 1):
        return _fail("target_at_border", pol_used, 1, thr)

    # Refine on a fixed box around the candidate (1.2 × the expected size + 1 px each side):
    # the segmented region itself changes with the noise realisation (thin parts of the target
    # hover around the threshold), which would move the centroid more than the noise on the
    # weights does; a box of fixed size does not.
    bw2 = 0.6 * ew + 1.0
    bh2 = 0.6 * eh + 1.0
    cx, cy = cu_l - a_u0, cv_l - a_v0
    sel = labels == lab
    # The first box must hold the candidate's strongest response. A target merged with a
    # clutter fringe (noise of a cloud edge next to it above a threshold that a flat,
    # saturated sky made low) has its centroid between the two, up to 12 px off the target:
    # start from the peak, which is the target's, then (docs/vision.md 8.0.5).
    py, px = divmod(int(np.argmax(np.where(sel, F, -np.inf))), F.shape[1])
    if abs(px - cx) > bw2 or abs(py - cy) > bh2:
        cx, cy = float(px), float(py)
    # A part cut out of a too-large blob (split_frac) is refined on its own pixels above
    # the cut: the box around it still holds the fringe it was merged with.
    mref = (sel & (cuts[lab] < F)) if lab in cuts else None
    wref = wmap if mref is None else np.where(mref, wmap, 0.0)
    refined = None
    for _ in range(2):
        x0b, x1b = max(int(np.floor(cx - bw2)), 0), min(int(np.ceil(cx + bw2)), aw - 1)
        y0b, y1b = max(int(np.floor(cy - bh2)), 0), min(int(np.ceil(cy + bh2)), ah - 1)
        wb = wref[y0b : y1b + 1, x0b : x1b + 1]
        Wt = float(wb.sum())
        if Wt <= 0:
            break
        xs = np.arange(x0b, x1b + 1, dtype=float)
        ys = np.arange(y0b, y1b + 1, dtype=float)
        mb = None if mref is None else mref[y0b : y1b + 1, x0b : x1b + 1]
        cx = float((wb.sum(axis=0) @ xs) / Wt)
        cy = float((wb.sum(axis=1) @ ys) / Wt)
        refined = (xs, ys, Wt, mb)
    if refined is None:
        # No response in the box around the candidate's centroid (a ring-like blob, its
        # centre empty): not a compact target, and no centroid to refine.
        return _fail("mf_none", pol_used, 0, thr)
    xs, ys, Wt, mb = refined  # the last box with weights (a later empty one is not used)
    cu_l, cv_l = cx + a_u0, cy + a_v0
    # Covariance of the weighted centroid under white noise on the weights (on the pixels
    # that carry weights).
    gx, gy = np.meshgrid(xs - cx, ys - cy)
    if mb is not None:
        gx, gy = gx * mb, gy * mb
    M = np.array([[np.sum(gx * gx), np.sum(gx * gy)], [np.sum(gx * gy), np.sum(gy * gy)]])
    M /= Wt * Wt
    raw = crop[ov : ov + ah, ou : ou + aw]
    sn = noise_sigma(raw)
    if not np.isfinite(sn) or sn <= 0:
        sn = sigma_floor
    # The weights are the filtered image: its background spread (σ_BH) includes clutter
    # residues the white-noise estimate of the raw image does not see.
    sn = max(sn, sigma)
    eta = _correlation_inflation(F - mu, ~(labels > 0))
    cov = cov_scale * eta * sn * sn * M + (cov_floor_px**2) * np.eye(2)
    peak = float(F[sel].max())
    snr_out = float((peak - mu) / sigma)
    by_near = by_near or (use_near and snr_out < min_snr)
    return BlobResult(True, (float(cu_l), float(cv_l)), cov, 1, pol_used, int(counts[lab]),
                      snr_out, float(thr), None, near=by_near)


#: width of the background ring of :func:`is_attached`, px; its box must be wider than twice
#: this, so ``reach_px`` ≥ ``ATTACH_MIN_REACH_PX``
ATTACH_RING_PX = 6
ATTACH_MIN_REACH_PX = ATTACH_RING_PX + 1


def is_attached(image: np.ndarray, uv, polarity: str, reach_px: int,
                valid_mask: np.ndarray | None = None) -> bool:
    """Is a morphological candidate part of an extended structure of the image?

    The grey levels around the candidate are cut halfway between its core (the darkest
    pixel of the 3×3 at its centroid; the brightest for a bright candidate) and the local
    background (the median of the ``ATTACH_RING_PX`` border of the ``2·reach_px + 1`` box
    around it); the candidate is *attached* when the 4-connected region of pixels beyond the
    cut that holds its core reaches ``reach_px`` from it (Chebyshev distance) in some
    direction, or runs off the image where the box is cut by the image's edge. A target seen
    against the sky is an isolated region a few pixels across; a bump of a skyline, the tip
    of a ridge or a cloud's edge, which the top/bottom-hat isolates just as well, is the end
    of a region that goes on.

    Parameters
    ----------
    image : ndarray, shape (H, W)
        The grey frame.
    uv : (float, float)
        The candidate's centroid, px (pixel centres at integers, as everywhere in
        :mod:`vision`).
    polarity : {'dark', 'bright'}
        The candidate's polarity: darker or brighter than its background.
    reach_px : int
        Half-size of the examined box, px, at least ``ATTACH_MIN_REACH_PX``.
    valid_mask : ndarray of bool, shape (H, W), optional
        ``False`` marks pixels that belong neither to the region nor to the background (a
        static mask: burned-in text).

    Returns
    -------
    bool
        False also when the centroid is not finite or on the image's border, when fewer
        than a third of the ring's pixels are valid, or when the core is no darker (brighter)
        than the background: nothing to test.

    Raises
    ------
    ValueError
        ``polarity`` not 'dark' or 'bright'; ``reach_px`` below ``ATTACH_MIN_REACH_PX``.
    """
    if polarity not in ("dark", "bright"):
        raise ValueError(f"is_attached: polarity {polarity!r} must be 'dark' or 'bright'")
    if int(reach_px) < ATTACH_MIN_REACH_PX:
        raise ValueError(f"is_attached: reach_px {reach_px} must be >= {ATTACH_MIN_REACH_PX}")
    reach_px = int(reach_px)
    H, W = image.shape
    if not (np.isfinite(float(uv[0])) and np.isfinite(float(uv[1]))):
        return False
    x, y = int(round(float(uv[0]))), int(round(float(uv[1])))
    if not (1 <= x < W - 1 and 1 <= y < H - 1):
        return False
    x0, x1, y0, y1 = max(0, x - reach_px), min(W, x + reach_px + 1), max(0, y - reach_px), \
        min(H, y + reach_px + 1)
    win = image[y0:y1, x0:x1].astype(np.float32)
    if polarity == "bright":
        win = -win
    r = ATTACH_RING_PX
    if win.shape[0] <= 2 * r or win.shape[1] <= 2 * r:
        return False
    ring_sel = np.ones(win.shape, bool)
    ring_sel[r:-r, r:-r] = False
    valid = None if valid_mask is None else np.asarray(valid_mask[y0:y1, x0:x1], dtype=bool)
    if valid is not None:
        n_ring = int(ring_sel.sum())
        ring_sel &= valid
        if 3 * int(ring_sel.sum()) < n_ring:
            return False
    cx, cy = x - x0, y - y0
    core3 = win[cy - 1:cy + 2, cx - 1:cx + 2]
    dy, dx = np.unravel_index(int(np.argmin(core3)), core3.shape)
    core = float(core3[dy, dx])
    bg = float(np.median(win[ring_sel]))
    if not bg > core:
        return False
    region = (win <= core + 0.5 * (bg - core)).astype(np.uint8)
    if valid is not None:
        region &= valid.astype(np.uint8)
    _, labels = cv2.connectedComponents(region, connectivity=4)
    k = labels[cy - 1 + dy, cx - 1 + dx]
    if k == 0:
        return False
    ys, xs = np.nonzero(labels == k)
    if max(np.abs(xs - cx).max(), np.abs(ys - cy).max()) >= reach_px:
        return True
    # the box cut by the image's edge: a region running off the image goes on beyond it
    h, w = win.shape
    return bool((x0 == 0 and xs.min() == 0) or (x1 == W and xs.max() == w - 1)
                or (y0 == 0 and ys.min() == 0) or (y1 == H and ys.max() == h - 1))
