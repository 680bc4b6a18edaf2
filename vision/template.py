"""Template update (paper Section 4.3, eq. 7), Harris re-centring and scale adaptation.

A template is a float32 grey patch whose geometric centre ``((w-1)/2, (h-1)/2)`` is the
target's reference point (:func:`vision.matching.template_center`).

* :func:`should_update` is eq. (7): renew the template when ``τ_tr,in < γmax < τ_upd``; a
  higher score means the appearance has not changed, a lower one was not a confirmed track.
* :func:`update_template` cuts a patch of the current template's size centred at the measured
  sub-pixel position (``cv2.getRectSubPix``, bilinear, so a fractional measurement does not
  shift the template by up to half a pixel), then re-centres it to avoid drift. ``'harris'``
  (the paper) moves the centre to the strongest Harris corner (``cv2.cornerHarris``) found
  within ``max_shift_px``; the corner detector's window is set to the expected target size, so
  that for a compact target the strongest response is the target's middle (with a 3 px window
  it would be one of the target's own corners, a few pixels off-centre, and the tracker would
  then report that corner instead of the target). ``'centroid'`` uses the bottom/top-hat
  weighted centroid instead. The corner/centroid is refined to sub-pixel before re-cutting.
* :func:`scale_template` resizes a template by a factor about its centre (exact centre
  mapping with ``cv2.warpAffine``, Gaussian pre-filter when shrinking against aliasing);
  :func:`adapt_template_scale` applies it when the hinted range differs from the template's.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from vision.matching import subpixel_peak, template_center
from vision.morphology import hat_filter, structuring_element_size, template_polarity

__all__ = [
    "MIN_TEMPLATE_PX",
    "RECENTER_SIGMA_PX",
    "TemplateUpdate",
    "adapt_template_scale",
    "center_template",
    "corner_offset",
    "extract_patch",
    "harris_center",
    "scale_template",
    "should_update",
    "update_template",
]

MIN_TEMPLATE_PX = 3

#: Standard deviation of a re-centring shift, px: the strongest-corner position was measured
#: at 0.03–0.18 px RMS on synthetic 5–15 px targets with noise σ = 1–3 (more in heavier noise);
#: 0.3 px is what a template re-centred on it adds to its reference uncertainty.
RECENTER_SIGMA_PX = 0.3


@dataclass(frozen=True)
class TemplateUpdate:
    """A new template cut from the image.

    Attributes
    ----------
    ok : bool
    template : ndarray, shape (h, w), float32, or None
        Read-only.
    center_uv : tuple of float
        Image position of the new template's centre, px.
    shift_uv : tuple of float
        Re-centring shift applied (new centre minus measurement), px.
    reason : str or None
        ``'target_at_border'`` (the patch leaves the image), ``'masked'`` (it covers masked
        pixels) or, with ``ok`` True, a note such as ``'recenter_rejected'`` (shift too large).
    """

    ok: bool
    template: np.ndarray | None
    center_uv: tuple[float, float]
    shift_uv: tuple[float, float]
    reason: str | None = None


def should_update(score: float, tau_tr_in: float, tau_upd: float) -> bool:
    """Eq. (7): ``tau_tr_in < score < tau_upd``."""
    return bool(tau_tr_in < score < tau_upd)


def _readonly(a: np.ndarray) -> np.ndarray:
    a = np.array(a, dtype=np.float32, order="C", copy=True)  # never freeze the caller's array
    a.setflags(write=False)
    return a


def extract_patch(
    image: np.ndarray,
    center_uv: tuple[float, float],
    size_wh: tuple[int, int],
    valid_mask: np.ndarray | None = None,
) -> tuple[np.ndarray | None, str | None]:
    """Cut a ``w × h`` float32 patch whose centre is at the sub-pixel ``center_uv``.

    Returns ``(patch, None)`` or ``(None, reason)`` when the patch would leave the image
    (``'target_at_border'``) or cover masked pixels (``'masked'``).
    """
    w, h = int(size_wh[0]), int(size_wh[1])
    H, W = image.shape[:2]
    u, v = float(center_uv[0]), float(center_uv[1])
    if not (np.isfinite(u) and np.isfinite(v)):
        return None, "target_at_border"
    cu, cv_ = template_center((h, w))
    # Pixels read by bilinear interpolation: floor(u - cu) .. floor(u - cu) + w (inclusive).
    x0, y0 = int(np.floor(u - cu)), int(np.floor(v - cv_))
    if x0 < 0 or y0 < 0 or x0 + w >= W or y0 + h >= H:
        return None, "target_at_border"
    if valid_mask is not None and not valid_mask[y0 : y0 + h + 1, x0 : x0 + w + 1].all():
        return None, "masked"
    # getRectSubPix's centre convention: the patch centre (w-1)/2 maps to center_uv.
    src = image[y0 : y0 + h + 1, x0 : x0 + w + 1]
    if src.dtype not in (np.uint8, np.float32):
        src = src.astype(np.float32)
    patch = cv2.getRectSubPix(src, (w, h), (u - x0, v - y0), patchType=cv2.CV_32F)
    return patch, None


def harris_center(
    patch: np.ndarray, block_size: int, max_shift_px: float, k: float = 0.04
) -> tuple[float, float] | None:
    """Offset of the strongest Harris corner from the patch centre, px, or None.

    Parameters
    ----------
    patch : ndarray, shape (h, w), float32
        Image patch centred on the current estimate, with room for the corner window.
    block_size : int
        ``cv2.cornerHarris`` neighbourhood (odd; the expected target size).
    max_shift_px : float
        Search radius around the centre (Chebyshev), px.
    k : float
        Harris parameter.
    """
    h, w = patch.shape
    bs = max(3, int(block_size) | 1)
    R = cv2.cornerHarris(np.ascontiguousarray(patch, np.float32), bs, 3, k)
    cu, cv_ = template_center(patch.shape)
    r = int(np.floor(max_shift_px))
    x_a, x_b = int(np.ceil(cu - r)), int(np.floor(cu + r))
    y_a, y_b = int(np.ceil(cv_ - r)), int(np.floor(cv_ + r))
    x_a, y_a = max(x_a, 1), max(y_a, 1)
    x_b, y_b = min(x_b, w - 2), min(y_b, h - 2)
    if x_a > x_b or y_a > y_b:
        return None
    sub = R[y_a : y_b + 1, x_a : x_b + 1]
    if not np.isfinite(sub).all() or sub.max() <= 0:
        return None
    iy, ix = np.unravel_index(int(np.argmax(sub)), sub.shape)
    y, x = iy + y_a, ix + x_a
    du, dv, _, _, _ = subpixel_peak(R[y - 1 : y + 2, x - 1 : x + 2], "quadratic")
    return float(x + du - cu), float(y + dv - cv_)


def _centroid_center(
    patch: np.ndarray, expected_wh_px: tuple[float, float], max_shift_px: float
) -> tuple[float, float] | None:
    pol = template_polarity(patch, core_wh=expected_wh_px)
    if pol == "both":
        return None
    kw, kh = structuring_element_size(expected_wh_px, 1.5)
    F = hat_filter(patch, (kw, kh), pol)
    F = np.maximum(F - np.median(F), 0.0)
    h, w = patch.shape
    cu, cv_ = template_center(patch.shape)
    # Centroid within the expected target box around the centre (not the whole patch, whose
    # corners may hold clutter).
    hw, hh = 0.6 * expected_wh_px[0] + max_shift_px, 0.6 * expected_wh_px[1] + max_shift_px
    x_a, x_b = max(int(np.floor(cu - hw)), 0), min(int(np.ceil(cu + hw)), w - 1)
    y_a, y_b = max(int(np.floor(cv_ - hh)), 0), min(int(np.ceil(cv_ + hh)), h - 1)
    sub = F[y_a : y_b + 1, x_a : x_b + 1]
    tot = float(sub.sum())
    if tot <= 0:
        return None
    xs = np.arange(x_a, x_b + 1, dtype=float)
    ys = np.arange(y_a, y_b + 1, dtype=float)
    return float(sub.sum(axis=0) @ xs / tot - cu), float(sub.sum(axis=1) @ ys / tot - cv_)


def corner_offset(
    image: np.ndarray,
    center_uv: tuple[float, float],
    size_wh: tuple[int, int],
    expected_wh_px: tuple[float, float],
    method: str = "harris",
    max_shift_px: float = 3.0,
    valid_mask: np.ndarray | None = None,
    harris_k: float = 0.04,
) -> tuple[float, float] | None:
    """Offset of the strongest Harris corner (or the filtered centroid) from ``center_uv``.

    The re-centring measurement of :func:`update_template`, on a patch of the template's size
    plus room for the corner window; None where it cannot be measured.

    Parameters
    ----------
    image : ndarray, shape (H, W)
    center_uv : (u, v)
        Current estimate of the target centre, px.
    size_wh : (w, h)
        Template size, px.
    expected_wh_px : (w, h)
        Expected target size, px (the corner window).
    method : {'harris', 'centroid'}
    max_shift_px : float
        Search radius, px.
    valid_mask : ndarray of bool, optional
    harris_k : float

    Returns
    -------
    (du, dv) or None
    """
    if method not in ("harris", "centroid"):
        raise ValueError(f"method: {method!r} not in ('harris', 'centroid')")
    w, h = int(size_wh[0]), int(size_wh[1])
    u, v = float(center_uv[0]), float(center_uv[1])
    # A larger patch gives the corner window its full support around every candidate.
    bs = max(3, int(round(max(expected_wh_px))) | 1)
    margin = int(np.ceil(max_shift_px)) + bs // 2 + 2
    big, _ = extract_patch(image, (u, v), (w + 2 * margin, h + 2 * margin), valid_mask)
    if big is None:  # near the border: re-centre within the template itself
        big, _ = extract_patch(image, (u, v), (w, h), valid_mask)
    if big is None:
        return None
    if method == "harris":
        return harris_center(big, bs, max_shift_px, harris_k)
    return _centroid_center(big, expected_wh_px, max_shift_px)


def update_template(
    image: np.ndarray,
    center_uv: tuple[float, float],
    size_wh: tuple[int, int],
    expected_wh_px: tuple[float, float],
    recenter: str = "harris",
    max_shift_px: float = 3.0,
    valid_mask: np.ndarray | None = None,
    harris_k: float = 0.04,
    deadband_px: float = 0.5,
    ref_offset: tuple[float, float] = (0.0, 0.0),
) -> TemplateUpdate:
    """Cut a new template at the measured position and re-centre it (paper Section 4.3).

    Parameters
    ----------
    image : ndarray, shape (H, W)
        Current grey frame.
    center_uv : (u, v)
        Measured sub-pixel target position, px.
    size_wh : (w, h)
        Template size (that of the current template), px.
    expected_wh_px : (w, h)
        Expected target size from the range hint, px (Harris window, centroid box).
    recenter : {'harris', 'centroid', 'none'}
    max_shift_px : float
        Largest accepted re-centring shift, px.
    valid_mask : ndarray of bool, shape (H, W), optional
    harris_k : float
    deadband_px : float
        Shifts up to this size (Chebyshev), px, are not applied: the corner position is itself
        uncertain by ~0.1 px (synthetic 15×10 px target, noise σ = 3), more than the NCC peak
        (~0.03 px), so re-centring on every update would add noise instead of removing drift.
        Drift is corrected once it exceeds the deadband.
    ref_offset : (du, dv)
        Where the corner (or centroid) should sit relative to the target's reference point,
        px: the offset measured when the track started (:func:`corner_offset` at the
        detection). The re-centring restores it instead of putting the corner itself at the
        centre: the strongest corner of the octocopter is its body, while the reference point
        (the label centroid the database templates are centred on) lies lower, between body
        and legs; without it every re-centring would move the reference by that ~1.5 px.

    Returns
    -------
    TemplateUpdate
    """
    if recenter not in ("harris", "centroid", "none"):
        raise ValueError(f"recenter: {recenter!r} not in ('harris', 'centroid', 'none')")
    w, h = int(size_wh[0]), int(size_wh[1])
    u, v = float(center_uv[0]), float(center_uv[1])
    shift = (0.0, 0.0)
    note = None
    if recenter != "none" and max_shift_px > 0:
        off = corner_offset(image, (u, v), (w, h), expected_wh_px, recenter, max_shift_px,
                            valid_mask, harris_k)
        if off is not None:
            off = (off[0] - float(ref_offset[0]), off[1] - float(ref_offset[1]))
        if off is None or max(abs(off[0]), abs(off[1])) > max_shift_px:
            note = "recenter_rejected"
        elif max(abs(off[0]), abs(off[1])) > deadband_px:
            shift = off
    cu_new, cv_new = u + shift[0], v + shift[1]
    patch, reason = extract_patch(image, (cu_new, cv_new), (w, h), valid_mask)
    if patch is None and shift != (0.0, 0.0):
        cu_new, cv_new, shift = u, v, (0.0, 0.0)
        patch, reason = extract_patch(image, (u, v), (w, h), valid_mask)
    if patch is None:
        return TemplateUpdate(False, None, (u, v), (0.0, 0.0), reason)
    if float(patch.std()) < 1e-6:
        return TemplateUpdate(False, None, (u, v), (0.0, 0.0), "flat_template")
    return TemplateUpdate(True, _readonly(patch), (cu_new, cv_new), shift, note)


def center_template(template: np.ndarray, centre_px: tuple[float, float]) -> np.ndarray:
    """Shift a template so that the target point ``centre_px`` lands on its geometric centre.

    Database templates carry the labelled target centroid in template pixels, which need not
    be the geometric centre that :mod:`vision.matching` reports. The shift is exact
    (``cv2.warpAffine``, bicubic, replicated border: the template's margin is background).

    Parameters
    ----------
    template : ndarray, shape (h, w)
    centre_px : (u, v)
        Target point in template pixels (origin at the top-left pixel centre), px.

    Returns
    -------
    ndarray, shape (h, w), float32, read-only
    """
    t = np.asarray(template, dtype=np.float32)
    h, w = t.shape
    cu, cv_ = template_center((h, w))
    du, dv = cu - float(centre_px[0]), cv_ - float(centre_px[1])
    if not (np.isfinite(du) and np.isfinite(dv)):
        raise ValueError(f"centre_px: {centre_px} must be finite")
    if abs(du) > w / 2 or abs(dv) > h / 2:
        raise ValueError(f"centre_px: {centre_px} lies outside the {w}x{h} template")
    if du == 0.0 and dv == 0.0:
        return _readonly(t)
    M = np.array([[1.0, 0.0, du], [0.0, 1.0, dv]])
    out = cv2.warpAffine(t, M, (w, h), flags=cv2.INTER_CUBIC, borderMode=cv2.BORDER_REPLICATE)
    return _readonly(out)


def scale_template(template: np.ndarray, factor: float) -> np.ndarray | None:
    """Resize a template by ``factor`` about its centre; None if it would be < 3 px.

    The output size is the odd integer nearest to ``factor × size`` per axis and the centre
    maps exactly onto the centre (``cv2.warpAffine``), so scaling never shifts the reference
    point. When shrinking, a Gaussian pre-filter (σ = 0.5·sqrt(1/factor² − 1)) limits aliasing.

    Parameters
    ----------
    template : ndarray, shape (h, w)
    factor : float
        > 0; apparent size ratio, i.e. ``template_range / hinted_range``.

    Returns
    -------
    ndarray, float32, read-only, or None
    """
    if not np.isfinite(factor) or factor <= 0:
        raise ValueError(f"factor: {factor} must be positive")
    t = np.asarray(template, dtype=np.float32)
    h, w = t.shape
    nw = int(round(w * factor))
    nh = int(round(h * factor))
    if nw % 2 == 0:  # odd sizes keep the centre on a pixel centre
        nw += 1
    if nh % 2 == 0:
        nh += 1
    if nw < MIN_TEMPLATE_PX or nh < MIN_TEMPLATE_PX:
        return None
    if factor < 1.0:
        s = 0.5 * np.sqrt(1.0 / factor**2 - 1.0)
        if s > 0.2:
            t = cv2.GaussianBlur(t, (0, 0), s, borderType=cv2.BORDER_REPLICATE)
    cu, cv_ = template_center((h, w))
    nu, nv = template_center((nh, nw))
    M = np.array([[factor, 0.0, nu - factor * cu], [0.0, factor, nv - factor * cv_]])
    out = cv2.warpAffine(t, M, (nw, nh), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    return _readonly(out)


def adapt_template_scale(
    template: np.ndarray, template_range_m: float, range_m: float, tol: float = 0.1
) -> tuple[np.ndarray | None, float]:
    """Resize ``template`` to the hinted range if the ranges differ by more than ``tol``.

    Parameters
    ----------
    template : ndarray, shape (h, w)
    template_range_m : float
        Range at which the template was taken, m.
    range_m : float
        Hinted range now, m.
    tol : float
        Relative difference ``|template_range/range - 1|`` above which the template is resized.

    Returns
    -------
    template : ndarray or None
        The (possibly resized) template, None if resizing makes it smaller than 3 px.
    range_m : float
        The range the returned template corresponds to.
    """
    if not (np.isfinite(template_range_m) and template_range_m > 0):
        raise ValueError(f"template_range_m: {template_range_m} must be positive")
    if not (np.isfinite(range_m) and range_m > 0):
        raise ValueError(f"range_m: {range_m} must be positive")
    factor = template_range_m / range_m
    if abs(factor - 1.0) <= tol:
        return template, template_range_m
    out = scale_template(template, factor)
    return out, (range_m if out is not None else template_range_m)
