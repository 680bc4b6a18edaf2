"""Frame-to-frame registration of the background around a target (beyond the paper).

Why
---
The tracking prediction, eq. (4), carries the previous LOS through the autopilot's attitude
change between the two frames. That change is only as good as the autopilot: on the
simulated flight tests its per-sample noise alone (0.35° per axis on ft2/ft3) is ~8.6 px per
axis between two frames at f = 1000 px, and its smooth tilt and heading errors add a drift
that grows while a track coasts over failed frames. At 1 Hz the target then sits 10–30 px off
the prediction, at the edge of the 50 × 50 window or beyond it, and a clutter blob near the
window centre is as likely as the target (docs/vision.md §8.0.15).

The background behind the target — the horizon, a tree line or a ridge kilometres away,
clouds — moves in the image by the camera's *true* rotation (its parallax over one frame
interval is a fraction of a pixel). Matching a patch of the reference frame (the last frame in
which the target was measured) around the target's position there against the current frame
measures that motion where the target is; the difference between where the background went
and where the autopilot's attitude change put it is the autopilot's error at that pixel, and
the target's prediction is corrected by it.

The measurement
---------------
``cv2.matchTemplate`` with ``TM_CCOEFF_NORMED`` (invariant to the auto-exposure's gain and
offset) of the ``patch_wh`` patch centred on the reference pixel, over the offsets within
``radius_px`` of the attitude-predicted position. What the patch holds decides what is
measured: a textured one (a ridge, a tree line, a cloud's rim) fixes both axes, a straight
horizon only the component across it, a clear sky nothing. The score surface says which. Its
``1 − R`` is the squared residual of the normalised patches (over 2N) and the residual at the
peak γ measures the noise: between two offsets that fit equally well (along a ridge) the noise
alone moves the score by about ``T = (1 − γ)·sqrt(2/N_eff)`` (``N_eff = N / cell_px²``, the
independent pixels of a smooth image), so an offset scoring R gets the weight
``exp(−(γ − R)/T)``. Times the
prior ``N(0, prior_sigma_px² I)`` (the autopilot's error) and normalised over the searched
grid, that is the posterior of the correction; its mean is the correction (the peak's
sub-pixel position when one grid position holds most of it) and its spread the covariance —
across a horizon the correction follows the image, along it the attitude. A patch with too
little contrast (``min_std``) or whose peak is weak (``min_score``) or on the edge of the
search is no measurement.

The background near the target is not at infinity: the terrain behind a target a few degrees
below the horizon is a few hundred metres away, and the tracker's own velocity moves it by a
few pixels per second (parallax), as a drifting cloud layer does. That motion is smooth, so
the tracker carries the rate of the registered prediction's innovation (``reg_innov_carry``,
:mod:`vision.tracker`), the way ``tr_innov_carry`` carries the autopilot's drift.

The target itself is a few pixels inside the patch and moves with its own relative motion; it
pulls the peak only where the background has no texture, and there the pull is towards the
target, which is where the prediction should go.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np

from .matching import subpixel_peak

__all__ = ["Registration", "register_background"]

_NAN = float("nan")
_MIN_RING_PX = 8  # least width of the patch left around a hole (hole_wh), px


def _nan22() -> np.ndarray:
    return np.full((2, 2), np.nan)


@dataclass(frozen=True)
class Registration:
    """Outcome of :func:`register_background`.

    Attributes
    ----------
    ok : bool
        The background was measured (``shift`` is usable).
    shift : (du, dv)
        Correction to add to the attitude-based prediction, px: the posterior mean (module
        docstring); (0, 0) if not ``ok``.
    offset : (du, dv)
        Offset of the score's peak from the attitude-based prediction, px (sub-pixel); NaN if
        not ``ok``.
    cov : ndarray, shape (2, 2)
        Posterior covariance of ``shift``, px² (NaN if not ``ok``).
    score : float
        Peak NCC of the patch (NaN if none was computed).
    reason : str or None
        ``'no_reference'``, ``'hole_too_large'``, ``'outside_image'`` (the patch or the
        search misses the image),
        ``'flat_patch'`` (grey-level standard deviation below ``min_std``), ``'masked'``
        (the patch or the search touches masked pixels), ``'weak_peak'`` (below
        ``min_score``), ``'at_search_edge'`` (the peak lies on the edge of the searched
        offsets: the background moved farther than ``radius_px``, or the patch fits nowhere).
    """

    ok: bool
    shift: tuple[float, float] = (0.0, 0.0)
    offset: tuple[float, float] = (_NAN, _NAN)
    cov: np.ndarray = field(default_factory=_nan22)
    score: float = _NAN
    reason: str | None = None


def _fail(reason: str, score: float = _NAN) -> Registration:
    return Registration(False, score=score, reason=reason)


def register_background(
    ref_image: np.ndarray | None,
    image: np.ndarray,
    uv_ref: tuple[float, float],
    uv_guess: tuple[float, float],
    *,
    patch_wh: tuple[int, int] = (97, 65),
    radius_px: int = 30,
    prior_sigma_px: float = 10.0,
    min_score: float = 0.6,
    min_std: float = 2.0,
    floor_px: float = 0.3,
    cell_px: float = 3.0,
    valid_mask: np.ndarray | None = None,
    hole_wh: tuple[int, int] = (0, 0),
) -> Registration:
    """Where did the background at ``uv_ref`` of ``ref_image`` go in ``image``?

    Parameters
    ----------
    ref_image : ndarray, shape (H, W), or None
        Reference grey frame (the last one in which the target was measured).
    image : ndarray, shape (H, W)
        Current grey frame (same size and type).
    uv_ref : (u, v)
        Centre of the patch in the reference frame, px (the target's position there).
    uv_guess : (u, v)
        Where the attitude change moves that pixel (eq. (4) without relative motion), px.
    patch_wh : (w, h)
        Patch size, px (odd sizes keep the centre on a pixel).
    radius_px : int
        Offsets searched around ``uv_guess``, px per axis (≥ 2).
    prior_sigma_px : float
        1σ per axis of the attitude-based prediction's error, px (the prior of the fusion).
    min_score : float
        Lowest peak NCC accepted.
    min_std : float
        Lowest grey-level standard deviation of the patch, grey levels.
    floor_px : float
        Standard deviation added to the covariance per axis, px.
    cell_px : float
        Correlation length of the image, px: ``N_eff = N / cell_px²`` (module docstring).
    valid_mask : ndarray of bool, shape (H, W), optional
        ``False`` marks pixels that are not scene (burned-in text, which does not move with the
        background): a patch or search that touches them is ``'masked'``.
    hole_wh : (w, h)
        A rectangle of that size at the patch's centre is left out of the match, px (0: none).
        With the target there, the background alone is registered: on a flat sky the target
        is the patch's only structure and would otherwise be registered itself. A hole that
        leaves less than 8 px of patch on a side is refused (``'hole_too_large'``).

    Returns
    -------
    Registration
    """
    if ref_image is None:
        return _fail("no_reference")
    if ref_image.shape != image.shape:
        raise ValueError(f"ref_image: shape {ref_image.shape} differs from image {image.shape}")
    pw, ph = int(patch_wh[0]), int(patch_wh[1])
    r = int(radius_px)
    if pw < 3 or ph < 3 or r < 2:
        raise ValueError(f"patch_wh {patch_wh} must be >= 3 px and radius_px {radius_px} >= 2")
    H, W = image.shape[:2]
    ur, vr = float(uv_ref[0]), float(uv_ref[1])
    ug, vg = float(uv_guess[0]), float(uv_guess[1])
    if not all(math.isfinite(x) for x in (ur, vr, ug, vg)):
        return _fail("outside_image")
    # The patch: top-left at the integer pixel so that (ur, vr) is its centre to ±0.5 px; the
    # sub-pixel remainder is carried to the result.
    u0 = int(round(ur - 0.5 * (pw - 1)))
    v0 = int(round(vr - 0.5 * (ph - 1)))
    if u0 < 0 or v0 < 0 or u0 + pw > W or v0 + ph > H:
        return _fail("outside_image")
    # Offsets of the patch's top-left: the attitude-predicted one, ± r (one more each side so
    # that a peak at ±r can be refined and recognised as the search's edge).
    gu0 = int(round(u0 + (ug - ur)))
    gv0 = int(round(v0 + (vg - vr)))
    su0, sv0 = gu0 - r - 1, gv0 - r - 1
    su1, sv1 = gu0 + r + 1 + pw, gv0 + r + 1 + ph  # exclusive
    cu0, cv0, cu1, cv1 = max(su0, 0), max(sv0, 0), min(su1, W), min(sv1, H)
    if cu1 - cu0 < pw + 2 or cv1 - cv0 < ph + 2:
        return _fail("outside_image")
    if valid_mask is not None and not (valid_mask[v0:v0 + ph, u0:u0 + pw].all()
                                       and valid_mask[cv0:cv1, cu0:cu1].all()):
        return _fail("masked")
    patch_f = ref_image[v0:v0 + ph, u0:u0 + pw].astype(np.float32, copy=False)
    hw, hh = int(hole_wh[0]), int(hole_wh[1])
    mask = None
    if hw > 0 and hh > 0:
        if hw > pw - 2 * _MIN_RING_PX or hh > ph - 2 * _MIN_RING_PX:
            return _fail("hole_too_large")  # a ring too thin to register anything
        mask = np.ones((ph, pw), np.float32)
        mask[(ph - hh) // 2:(ph - hh) // 2 + hh, (pw - hw) // 2:(pw - hw) // 2 + hw] = 0.0
        if float(patch_f[mask > 0].std()) < min_std:
            return _fail("flat_patch")
    elif float(patch_f.std()) < min_std:
        return _fail("flat_patch")
    region = image[cv0:cv1, cu0:cu1].astype(np.float32, copy=False)
    R = cv2.matchTemplate(region, patch_f, cv2.TM_CCOEFF_NORMED, mask=mask)
    R = np.where(np.isfinite(R), R, -1.0)
    j, i = np.unravel_index(int(np.argmax(R)), R.shape)  # row (v), column (u)
    score = float(R[j, i])
    if not score >= min_score:
        return _fail("weak_peak", score)
    # Offset of the background (the patch centre) from the guess at every searched position,
    # px; a peak on the edge of the search means it moved farther (or fits nowhere).
    if i in (0, R.shape[1] - 1) or j in (0, R.shape[0] - 1):
        return _fail("at_search_edge", score)
    ou = cu0 + np.arange(R.shape[1]) + 0.5 * (pw - 1) + (ur - (u0 + 0.5 * (pw - 1))) - ug
    ov = cv0 + np.arange(R.shape[0]) + 0.5 * (ph - 1) + (vr - (v0 + 0.5 * (ph - 1))) - vg
    du, dv, _, _, _ = subpixel_peak(R[j - 1:j + 2, i - 1:i + 2], "quadratic")
    d_peak = np.array([ou[i] + du, ov[j] + dv])
    # Weight of every offset from its score. 1 − R is the squared residual of the normalised
    # patches (over 2N), and the residual at the peak measures the noise; between two offsets
    # that fit equally well (along a ridge) the noise alone moves the score by about
    # (1 − γ)·sqrt(2/N_eff), N_eff = N / cell_px² the independent pixels of a smooth image.
    # Scores that far below the peak are as plausible as the peak: exp(−(γ − R)/T) with
    # that T. Times the prior, normalised over the grid: a ridge (a straight horizon) leaves
    # the prior along it, a flat sky everywhere.
    n_eff = (pw * ph if mask is None else float(mask.sum())) / float(cell_px) ** 2
    temp = max(1.0 - score, 1e-4) * math.sqrt(2.0 / n_eff)
    L = -(score - R.astype(np.float64)) / temp
    OU, OV = np.meshgrid(ou, ov)
    L -= 0.5 * (OU * OU + OV * OV) / prior_sigma_px ** 2
    w = np.exp(L - L.max())
    w /= w.sum()
    mean = np.array([(w * OU).sum(), (w * OV).sum()])
    xu, xv = OU - mean[0], OV - mean[1]
    cov = np.array([[(w * xu * xu).sum(), (w * xu * xv).sum()],
                    [(w * xu * xv).sum(), (w * xv * xv).sum()]]) + floor_px ** 2 * np.eye(2)
    if w.max() > 0.5:
        # One grid position holds the posterior: its sub-pixel peak is the estimate.
        mean = d_peak
    return Registration(True, (float(mean[0]), float(mean[1])),
                        (float(d_peak[0]), float(d_peak[1])), cov, score, None)
