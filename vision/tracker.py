"""The detection/tracking state machine of the paper's Figure 3, one track per target.

Per frame and target::

    no track ──► DETECTION: database template of the hinted range (scaled to it), NCC over the
                 stripe v_pr ± W_v,det/2 (eqs. 1–2); γmax > τ_det → detected, template cut
                 from the image (Section 4.3), track starts.
    track ────► TM-INSIDE: NCC in the W_u,tr × W_v,tr window around the eq. (4) prediction;
                 γmax > τ_tr,in → tracked (template renewed if τ_tr,in < γmax < τ_upd, eq. 7)
             └► MF: bottom/top-hat in the same window, exactly one candidate → tracked
             └► TM-OUTSIDE: NCC over the whole image, γmax > τ_tr,out → tracked
             └► failure; after N_d consecutive failures the track is deleted (back to detection).

Every path that yields no measurement returns a :class:`TrackResult` with ``method='NONE'``
and a ``reason``; nothing in a frame's data raises. Reasons:

``unreadable_frame``       image missing, empty, of an unsupported type, or not finite
``frame_size_mismatch``    image size differs from the camera's
``nan_hint``               attitude or relative position not finite / not a rotation
``no_hint``                no relative position nor range while detecting
``behind_camera``          the hinted target is behind the image plane (status not_in_fov)
``empty_stripe``           the detection stripe misses the image (status not_in_fov; not after
                           ``det_full_after`` failed searches, which search every row)
``no_template_for_range``  the database has no template for the hinted range, or it is unusable
``template_too_large``     the template does not fit the image
``window_outside_image``   the tracking window misses the image (TM-inside and MF skipped)
``target_at_border``       best match or blob touches the image edge (the target may be cut)
``masked``                 every candidate position overlaps the static mask
``below_threshold``        γmax not above the threshold
``det_attached``           the detection peak is below ``det_attach_gamma`` and part of an
                           extended structure (:func:`vision.morphology.is_attached`); counts
                           as a failed search (``det_widen``, ``det_full_after``)
``mf_none``, ``mf_ambiguous``  no / several morphological candidates
``mf_unverified``          the single candidate does not resemble the target
                           (``mf_verify_min``, :func:`_mf_verify`)
``mf_gated``               the single candidate is faint and far from the prediction
                           (``mf_gate_px``, ``mf_gate_snr``, :func:`_mf_gate`)
``mf_attached``            the single candidate is part of an extended structure (a skyline
                           bump, a ridge's tip), faint and off the prediction
                           (``mf_attach_px``, ``mf_attach_snr``, :func:`_mf_attach_gate`)
``mf_unconfirmed``         the single candidate would be the next of ``mf_chain_n`` MF fixes
                           in a row while the template fits nowhere in the window
                           (``mf_chain_gamma``; TM-outside follows)
``tm_gated``               the TM-inside match is far from the prediction, not distinct and
                           unlike the template in grey levels (``tm_gate_px``, :func:`_tm_gate`;
                           MF and TM-outside follow), or near it but unlike the template while
                           a near-tie rival is like it (``tm_tie_g2``, :func:`_tm_tie_gate`);
                           or the TM-outside match is farther than ``tm_out_reg_px`` from a
                           registered prediction
``tm_ambiguous``           a second NCC peak, beyond one target size from the best, also passes
                           the threshold (``tm_unique``: the template fits a ridge or a
                           look-alike as well as the target)
``background_lock``        the track followed background clutter: its second measurement in
                           a row where the background under the last one went, not where the
                           hinted relative motion took the target (``reg_lock_px``,
                           :func:`_lock_test`); the track is deleted
``assoc_other_target``     several targets: the measurement fits another target's hint
                           better than its own (:meth:`Tracker._hint_conflict`)
``det_ambiguous``          several targets detected together: this one's stripe peaks fit none
                           of the positions implied by the others, or equally well a second
                           assignment (one visible target, two hints) — see below

With ``tr_anchor`` (beyond the paper; set by ``coopnav track-sequence``) a failed TM-inside
is followed by ``TM_IN_ANCHOR`` and a failed TM-outside by ``TM_OUT_ANCHOR``: the same
search with the template the track started with (:func:`_anchor_match`); a success reports
method ``TM_IN`` / ``TM_OUT`` and renews the track's template there.

With ``tr_register`` (beyond the paper; on for flights, off for ``coopnav track-sequence``)
the eq. (4) prediction is corrected by the background's motion between the last measured
frame and this one (:mod:`vision.registration`: the autopilot's attitude-change error, seen
on the horizon and the terrain behind the target), ``REG:ok(<score>/<du>/<dv>)`` or
``REG:<reason>`` in ``detail``; with ``reg_always`` off only after TM-inside failed in the
eq. (4) window, which is then searched again in the registered one. An MF candidate close
to a registered prediction needs less contrast and wins over farther ones (``mf_near_px``,
``MF_NEAR`` in ``detail``).

Several targets (beyond the paper, which tracks one): tracks are served first, and a pixel
claimed by one target is not searched by the others. Targets without a track are detected
jointly: the eq. (1)–(2) error is mostly the tracker's attitude error, common to all targets,
so stripe peaks are assigned to targets through a common image offset (taken from a tracked
target when there is one) — see :func:`_associate`. A single target with no tracked
neighbour gets exactly the paper's detection.

For a tracking failure ``reason`` is the first *structural* cause met in the chain
(``nan_hint``, ``window_outside_image``, ``target_at_border``, ``masked``), else the outcome
of the morphological filter (``mf_none`` / ``mf_ambiguous``: what the window around the
prediction holds), else that of the last method; ``detail`` lists every step, e.g.
``TM_IN:below_threshold(0.712);MF:mf_ambiguous(2);TM_OUT:below_threshold(0.801)``.

Covariance of a measurement: the NCC peak's (``vision.matching``: peak curvature, noise level
and residual correlation) plus, for template-matching methods, the uncertainty of the
template's reference point (the covariance of the measurement it was cut at, accumulated over
updates, :class:`TrackState`); for MF the centroid's (``vision.morphology``).

Rotations (DESIGN §3): ``C_nb`` body → NED (the autopilot's coarse attitude), ``C_bc`` camera →
body. The paper's ``R_nb`` is our ``C_bn``; the predictions are in :mod:`vision.hints`.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, replace
from typing import NamedTuple

import cv2
import numpy as np

from vision.camera import PinholeCamera
from vision.hints import (
    expected_target_size_px,
    predict_detection,
    predict_tracking,
    stripe_rows,
    window_box,
)
from vision.matching import MatchResult, grey_ncc_at, match_candidates, match_template
from vision.morphology import is_attached, morphological_detect, structuring_element_size, template_polarity
from vision.params import TrackerParams
from vision.registration import register_background
from vision.template import (
    MIN_TEMPLATE_PX,
    RECENTER_SIGMA_PX,
    adapt_template_scale,
    center_template,
    corner_offset,
    should_update,
    update_template,
)

__all__ = [
    "METHODS",
    "STATUSES",
    "TargetInput",
    "TrackResult",
    "TrackState",
    "Tracker",
    "track_target",
]

STATUSES = ("detected", "tracked", "lost", "not_in_fov")
METHODS = ("DET", "TM_IN", "MF", "TM_OUT", "NONE")
_STRUCTURAL = ("nan_hint", "window_outside_image", "target_at_border", "masked")
_NAN = float("nan")
_CHI2_2_95 = 5.991  # χ²(2) quantiles: 95 %, 99.9 % (reg_lock_px)
_CHI2_2_999 = 13.816

TemplateSelector = Callable[[float], "tuple[np.ndarray, float] | None"]


def _ro(a: np.ndarray, dtype=float) -> np.ndarray:
    a = np.array(a, dtype=dtype)
    a.setflags(write=False)
    return a


_NAN3 = _ro(np.full(3, np.nan))
_NAN22 = _ro(np.full((2, 2), np.nan))
_NAN33 = _ro(np.full((3, 3), np.nan))
_ZERO22 = _ro(np.zeros((2, 2)))


@dataclass(frozen=True)
class TargetInput:
    """What the tracker knows about one target in one frame.

    Attributes
    ----------
    select_template : callable
        ``select_template(range_m) -> (template, template_range_m[, centre_px])`` or None: the
        database template for a range (grey 2-D array), the range it was taken at and,
        optionally, the target's centre in template pixels ``(u, v)`` (origin at the top-left
        pixel centre; default: the geometric centre ``((w-1)/2, (h-1)/2)``). Raising
        ``LookupError``/``ValueError`` or returning None means "no template". It may also
        return a *list* of such entries, best first (e.g. every template of the range bin):
        the detector then tries the first ``det_templates`` of them and keeps the best γmax.
    rho_n : array_like, shape (3,), optional
        Relative position tracker → target in NED, m (broadcast / DGPS); None if unknown.
        Detection needs it; while tracking it only supplies the range (and, with
        ``tr_relative_motion``, the relative motion), so a missing one is tolerated there.
    range_m : float, optional
        Range hint, m, overriding ``|rho_n|`` (e.g. from the target's expected image size).
    rho_n_rate : array_like, shape (3,), optional
        Relative velocity target − tracker in NED, m/s (the two vehicles' own velocity
        estimates, e.g. the broadcast one and the tracker's GNSS velocity). With
        ``tr_relative_motion`` the eq. (4) prediction is propagated with it (the extension
        the paper proposes after eq. 4); without it, the rate is the difference of
        successive ``rho_n`` (noisier: it carries the GNSS position noise of both epochs).
    """

    select_template: TemplateSelector
    rho_n: np.ndarray | None = None
    range_m: float | None = None
    rho_n_rate: np.ndarray | None = None


@dataclass(frozen=True)
class TrackResult:
    """Vision output for one target in one frame.

    Attributes
    ----------
    t : float
        Frame time, s.
    target : str
        Target name.
    status : {'detected', 'tracked', 'lost', 'not_in_fov'}
        ``detected``/``tracked``: a measurement (the target is declared in the image).
        ``lost``/``not_in_fov``: none; ``not_in_fov`` when the hint puts the target outside
        the image.
    method : {'DET', 'TM_IN', 'MF', 'TM_OUT', 'NONE'}
    u, v : float
        Sub-pixel (distorted) pixel of the target centre, px; NaN without a measurement, but
        for ``assoc_other_target`` the refused candidate's (with its ``los_c``, ``cov_uv``,
        ``cov_los``: a peak or blob that fits another target's hint better).
    los_c : ndarray, shape (3,)
        Unit LOS in the camera frame, undistorted (``camera.unproject``).
    cov_uv : ndarray, shape (2, 2)
        Pixel covariance, px².
    cov_los : ndarray, shape (3, 3)
        LOS covariance through the camera model (rank 2).
    score : float
        γmax of the method (for MF: γmax of the TM-inside that preceded it); for failures the
        last NCC computed, NaN if none.
    reason : str
        Why there is no measurement ('' when there is one).
    detail : str
        Every step tried, with its outcome.
    u_pr, v_pr : float
        Predicted pixel used to place the stripe / window, px (NaN if none).
    range_m : float
        Range used (template selection, element size), m.
    template_updated : bool
        A new template was cut from this frame (counts towards N_upd).
    snr : float
        MF only: the candidate's response above the background in σ_BH units.
    """

    t: float
    target: str
    status: str
    method: str
    u: float = _NAN
    v: float = _NAN
    los_c: np.ndarray = field(default_factory=lambda: _NAN3)
    cov_uv: np.ndarray = field(default_factory=lambda: _NAN22)
    cov_los: np.ndarray = field(default_factory=lambda: _NAN33)
    score: float = _NAN
    reason: str = ""
    detail: str = ""
    u_pr: float = _NAN
    v_pr: float = _NAN
    range_m: float = _NAN
    template_updated: bool = False
    snr: float = _NAN

    def __post_init__(self) -> None:
        if self.status not in STATUSES:
            raise ValueError(f"TrackResult.status: {self.status!r} not in {STATUSES}")
        if self.method not in METHODS:
            raise ValueError(f"TrackResult.method: {self.method!r} not in {METHODS}")
        if self.declared != (self.method != "NONE"):
            raise ValueError(f"TrackResult: status {self.status!r} with method {self.method!r}")

    @property
    def declared(self) -> bool:
        """The target is declared inside the image (a measurement exists)."""
        return self.status in ("detected", "tracked")

    @property
    def uv(self) -> np.ndarray:
        """``(u, v)``, px."""
        return np.array([self.u, self.v])


@dataclass(frozen=True)
class TrackState:
    """Per-target memory between frames (immutable; :func:`track_target` returns a new one).

    ``mode`` is ``'detect'`` (no track) or ``'track'``. ``template_src`` is the last template
    cut from an image (or taken from the database) at ``template_src_range_m``; ``template``
    is it rescaled to ``template_range_m`` (the working copy). ``los_c``, ``C_nb``, ``t``,
    ``rho_n`` and ``range_m`` are those of the last measurement; ``n_fail`` counts consecutive
    tracking failures; ``n_upd`` counts template updates over the whole run.
    ``rho_n_rate`` is the relative velocity given with the last measurement. ``corner_ref``
    is the offset of the re-centring corner from the reference point measured at the
    detection (``recenter_keep_offset``). ``memory`` is
    the last image template of a deleted track (at ``memory_range_m``): with
    ``det_memory`` the detector tries it besides the database template.
    ``template_cov`` (px²) is the uncertainty of the template's reference point: zero for a
    database template (centred by construction), the covariance of the measurement it was cut
    at otherwise. It is added to the covariance of every template-matching measurement made
    with it, since the error of the cut carries over to all of them, and so accumulates over
    updates as drift does — until a re-centring replaces it by the corner's own uncertainty
    (``RECENTER_SIGMA_PX``); with re-centring on, it is capped at deadband² + that.
    ``anchor`` is the template the track was detected (or started) with, at
    ``anchor_range_m``: drift-free, tried with ``tr_anchor`` when the track's own template
    fails. ``n_det_fail`` counts consecutive detections that searched a stripe and found
    nothing above τ_det (``det_widen``). ``n_mf`` counts the morphological fixes since the
    last template match or detection (``mf_chain_gamma``). ``ref_image`` and ``ref_uv`` are the
    frame and pixel of the last measurement (``tr_register``'s reference), ``n_lock`` the
    clutter measurements in a row (``reg_lock_px``).
    """

    mode: str = "detect"
    template: np.ndarray | None = None
    template_range_m: float = _NAN
    template_src: np.ndarray | None = None
    template_src_range_m: float = _NAN
    los_c: np.ndarray | None = None
    C_nb: np.ndarray | None = None
    t: float = _NAN
    rho_n: np.ndarray | None = None
    range_m: float = _NAN
    n_fail: int = 0
    n_upd: int = 0
    template_cov: np.ndarray = field(default_factory=lambda: _ZERO22)
    rho_n_rate: np.ndarray | None = None
    memory: np.ndarray | None = None
    memory_range_m: float = _NAN
    corner_ref: tuple = (0.0, 0.0)
    anchor: np.ndarray | None = None
    anchor_range_m: float = _NAN
    innov_rate: tuple = (0.0, 0.0)
    innov_rate_prev: tuple = (0.0, 0.0)
    n_det_fail: int = 0
    n_mf: int = 0
    ref_image: np.ndarray | None = None
    ref_uv: tuple = (_NAN, _NAN)
    n_lock: int = 0


@dataclass(frozen=True)
class _Frame:
    t: float
    image: np.ndarray | None  # grey, validated; None if unreadable
    bad_reason: str
    camera: PinholeCamera
    C_bc: np.ndarray
    C_nb: np.ndarray
    valid_mask: np.ndarray | None


# ------------------------------------------------------------------------------ helpers
def _grey(image, camera: PinholeCamera) -> tuple[np.ndarray | None, str]:
    """The frame as a 2-D grey array, or (None, reason)."""
    if not isinstance(image, np.ndarray) or image.size == 0:
        return None, "unreadable_frame"
    img = image
    if img.dtype not in (np.uint8, np.uint16, np.float32, np.float64):
        return None, "unreadable_frame"
    if img.ndim == 3 and img.shape[2] in (3, 4):
        code = cv2.COLOR_BGR2GRAY if img.shape[2] == 3 else cv2.COLOR_BGRA2GRAY
        if img.dtype == np.float64:
            img = img.astype(np.float32)
        img = cv2.cvtColor(img, code)
    elif img.ndim == 3 and img.shape[2] == 1:
        img = img[:, :, 0]
    elif img.ndim != 2:
        return None, "unreadable_frame"
    if img.dtype == np.float64:
        img = img.astype(np.float32)
    if img.dtype == np.float32 and not np.isfinite(float(img.sum())):
        return None, "unreadable_frame"
    if img.dtype != np.float32:
        # Once per frame, instead of once per search crop (several per frame).
        img = img.astype(np.float32)
    if img.shape != (camera.height, camera.width):
        return None, "frame_size_mismatch"
    return img, ""


def _finite_rho(rho_n) -> np.ndarray | None:
    if rho_n is None:
        return None
    try:
        r = np.asarray(rho_n, dtype=float).reshape(3)
    except (TypeError, ValueError):
        return None
    return r if np.all(np.isfinite(r)) and np.linalg.norm(r) > 0 else None


def _finite_vec(x) -> np.ndarray | None:
    if x is None:
        return None
    try:
        r = np.asarray(x, dtype=float).reshape(3)
    except (TypeError, ValueError):
        return None
    return r if np.all(np.isfinite(r)) else None


def _hint_range(target: TargetInput, rho: np.ndarray | None) -> float:
    if target.range_m is not None:
        try:
            r = float(target.range_m)
        except (TypeError, ValueError):
            return _NAN
        return r if np.isfinite(r) and r > 0 else _NAN
    return float(np.linalg.norm(rho)) if rho is not None else _NAN


def _expected_size(range_m: float, params: TrackerParams, camera: PinholeCamera):
    s = expected_target_size_px(range_m, (params.target_span_m,
                                          params.target_span_m * params.target_aspect), camera)
    return float(s[0]), float(s[1])


def _valid_template(tpl) -> np.ndarray | None:
    try:
        t = np.asarray(tpl)
    except (TypeError, ValueError):
        return None
    if t.ndim == 3 and t.shape[2] in (3, 4) and t.dtype in (np.uint8, np.uint16, np.float32):
        t = cv2.cvtColor(t, cv2.COLOR_BGR2GRAY if t.shape[2] == 3 else cv2.COLOR_BGRA2GRAY)
    if t.ndim != 2 or min(t.shape) < MIN_TEMPLATE_PX or not np.issubdtype(t.dtype, np.number):
        return None
    t = t.astype(np.float32)
    if not np.all(np.isfinite(t)) or float(t.std()) < 1e-6:
        return None
    t.setflags(write=False)
    return t


def _one_template(out):
    """(template, range) from one ``(template, range[, centre])`` entry, or None."""
    try:
        tpl, tpl_range, *rest = out
        tpl_range = float(tpl_range)
    except (TypeError, ValueError):
        return None
    tpl = _valid_template(tpl)
    if tpl is None or not (np.isfinite(tpl_range) and tpl_range > 0) or len(rest) > 1:
        return None
    if rest and rest[0] is not None:
        try:  # the database's labelled centre becomes the template's reference point
            tpl = center_template(tpl, (float(rest[0][0]), float(rest[0][1])))
        except (TypeError, ValueError, IndexError):
            return None
    return tpl, tpl_range


def _select(target: TargetInput, range_m: float, max_templates: int = 1):
    """Database templates for the range: a list of (template, range), best first, or None.

    ``select_template`` returns one ``(template, range[, centre])`` entry or a list of them
    (several templates of the range bin); unusable entries are dropped. Never raises.
    """
    try:
        out = target.select_template(range_m)
    except (LookupError, ValueError):
        return None
    if out is None:
        return None
    entries = out if isinstance(out, list) else [out]
    good = [t for t in (_one_template(e) for e in entries[: max(1, max_templates)])
            if t is not None]
    return good or None


def _scaled(tpl: np.ndarray, tpl_range: float, range_m: float, params: TrackerParams):
    if not params.scale_adapt or not np.isfinite(range_m):
        return tpl, tpl_range
    out, r = adapt_template_scale(tpl, tpl_range, range_m, params.scale_tol)
    if out is None:  # would be smaller than 3 px: keep the unscaled one
        return tpl, tpl_range
    return out, r


def _measurement(frame: _Frame, name: str, status: str, method: str, uv, cov_uv, score,
                 detail: str, u_pr: float, v_pr: float, range_m: float, updated: bool,
                 snr: float = _NAN) -> TrackResult:
    uv = np.asarray(uv, dtype=float)
    cov = np.asarray(cov_uv, dtype=float)
    # One unprojection gives both the LOS and its Jacobian (= camera.los_covariance's).
    los, J = frame.camera.unproject(uv, jacobian=True)
    cov_los = J @ cov @ J.T
    return TrackResult(t=frame.t, target=name, status=status, method=method, u=float(uv[0]),
                       v=float(uv[1]), los_c=_ro(los), cov_uv=_ro(cov), cov_los=_ro(cov_los),
                       score=float(score), reason="", detail=detail, u_pr=float(u_pr),
                       v_pr=float(v_pr), range_m=float(range_m), template_updated=updated,
                       snr=float(snr))


def _none(frame: _Frame, name: str, status: str, reason: str, detail: str,
          u_pr: float = _NAN, v_pr: float = _NAN, range_m: float = _NAN,
          score: float = _NAN) -> TrackResult:
    return TrackResult(t=frame.t, target=name, status=status, method="NONE", reason=reason,
                       detail=detail or reason, u_pr=float(u_pr), v_pr=float(v_pr),
                       range_m=float(range_m), score=float(score))


def _match_reason(m: MatchResult) -> str:
    return {"region_outside_image": "window_outside_image",
            "region_at_border": "target_at_border"}.get(m.reason or "", m.reason or "")


def _tm_filter(tpl: np.ndarray, exp_wh, params: TrackerParams, window: bool = False):
    """``(hat, raw_min)`` arguments of the matcher for this template (``tm_prefilter``);
    ``window``: a tracking-window match (``tr_hat_shape``)."""
    if params.tm_prefilter == "none":
        return None, None
    pol = params.polarity
    if pol == "auto":
        pol = template_polarity(tpl)
    if pol == "both":  # unclear polarity: grey levels (see vision.matching.hat_response)
        return None, None
    ks = structuring_element_size(exp_wh, params.se_scale)
    raw_min = params.tm_raw_min if params.tm_raw_min > -1.0 else None
    shape = params.hat_shape
    if window and params.tr_hat_shape != "same":
        shape = params.tr_hat_shape
    if shape != "rect":  # line elements (vision.morphology.line_hat_filter)
        return (ks, pol, shape), raw_min
    return (ks, pol), raw_min


def _match(frame: _Frame, tpl: np.ndarray, bounds, params: TrackerParams,
           exclude=(), exp_wh=None, gate: bool = True, window: bool | None = None
           ) -> MatchResult:
    # gate: the grey-level gate of the wide searches; window (default: not gate): a match in
    # the tracking window (TM-inside and the checks of its updates: tr_hat_shape)
    window = (not gate) if window is None else window
    hat, raw_min = (None, None) if exp_wh is None else _tm_filter(tpl, exp_wh, params, window)
    if not gate:
        raw_min = None
    # Peaks below every threshold are rejected whatever their covariance: skip computing it.
    floor = min(params.tau_det, params.tau_tr_in, params.tau_tr_out)
    # The strongest peak beyond one target size from the maximum (MatchResult.score2): the
    # main lobe of a compact target is about as wide as the target.
    radius = None if exp_wh is None else max(float(exp_wh[0]), float(exp_wh[1]), 3.0)
    return match_template(frame.image, tpl, bounds, frame.valid_mask, params.subpixel,
                          params.tm_cov_scale, params.tm_cov_floor_px, exclude, hat, raw_min,
                          floor, radius)


def _cut_template(frame: _Frame, uv, cov_uv, size_wh, expected_wh, params: TrackerParams,
                  recenter: bool = True, ref_offset=(0.0, 0.0)):
    """Cut a template at a measurement; returns (TemplateUpdate, reference covariance)."""
    # 'anchor' re-centres before the cut (_anchor_recenter), so the cut itself is plain.
    method = params.recenter if recenter and params.recenter != "anchor" else "none"
    upd = update_template(frame.image, (float(uv[0]), float(uv[1])), size_wh, expected_wh,
                          method, params.recenter_max_px,
                          frame.valid_mask, deadband_px=params.recenter_deadband_px,
                          ref_offset=ref_offset)
    cov = np.array(cov_uv, dtype=float)
    if method == "none":
        pass
    elif upd.ok and upd.shift_uv != (0.0, 0.0):
        # Re-centred: the reference is now the corner, whose error does not depend on the
        # history of the cuts.
        cov = RECENTER_SIGMA_PX**2 * np.eye(2)
    else:
        # The re-centring check keeps the reference within the deadband of the corner, so
        # its uncertainty stops growing there.
        cap = params.recenter_deadband_px**2 + RECENTER_SIGMA_PX**2
        w, V = np.linalg.eigh(0.5 * (cov + cov.T))
        cov = (V * np.minimum(w, cap)) @ V.T
    return upd, _ro(cov)


def _anchor_recenter(state: TrackState, frame: _Frame, uv, cov, range_m: float, exp_wh,
                     params: TrackerParams, exclude):
    """``recenter='anchor'``: where to cut an eq. (7) update so that it does not drift.

    Beyond the paper's Harris re-centring: the track's first template (the database one it
    was detected with, centred on the target's centroid by construction, at the current
    range) is matched within ``±recenter_max_px`` of the measurement in the current frame;
    its sub-pixel peak, when it scores at least ``recenter_anchor_min``, is where the new
    template is cut, and its covariance becomes the reference uncertainty (the error of
    earlier cuts no longer carries over). The Harris corner of a small octocopter is its body,
    not its centroid, so re-centring on it moved the reference by 1–2 px at every update (v
    error runs of ±1.6 px on the simulated flights). Returns ``(uv, cov, detail step)``; the
    measurement itself when the anchor does not fit.
    """
    if state.anchor is None or not np.isfinite(state.anchor_range_m):
        return uv, cov, "RECENTER:no_anchor"
    a_tpl, _ = _scaled(state.anchor, state.anchor_range_m, range_m, params)
    r = params.recenter_max_px
    m = _match(frame, a_tpl, (uv[0] - r, uv[0] + r, uv[1] - r, uv[1] + r), params, exclude,
               exp_wh, gate=False)
    if not (m.ok and m.score >= params.recenter_anchor_min and not m.at_image_border):
        return uv, cov, "RECENTER:anchor_rejected"
    # (Below every threshold the matcher skips the covariance: keep the measurement's.)
    a_cov = m.cov_uv if np.all(np.isfinite(m.cov_uv)) else cov
    return m.uv, a_cov, f"RECENTER:anchor({m.score:.3f})"


def _assoc_note(other: str) -> str:
    """``detail`` step of a measurement refused for another target (:meth:`Tracker.step`)."""
    if other.endswith("!"):
        return f"ASSOC:no_offset({other[:-1]})"
    return f"ASSOC:closer_to({other})"


def _distinct_update(frame: _Frame, upd, bounds, params: TrackerParams, exclude, exp_wh):
    """Keep a new template only if it is distinctive in the window it was cut from.

    A template cut where the target sits on an edge (the horizon, a cloud border) is mostly
    that edge: it then matches all along it, and the next TM-inside slides the track off the
    target with γ ≈ 0.99. Matched back over the tracking window of its own frame, a good
    template has one peak (itself, γ = 1); one whose strongest other peak (beyond one target
    size) would pass τ_tr,in is refused and the current template kept (``UPD:not_distinct``).
    """
    m = _match(frame, upd.template, bounds, params, exclude, exp_wh, gate=False)
    if m.ok and m.score2 > params.tau_tr_in:
        return replace(upd, ok=False, template=None, reason="not_distinct")
    return upd


# ------------------------------------------------------------------------------ detection
@dataclass(frozen=True)
class _DetJob:
    """A detection ready to match: template at the hinted range, stripe, prediction."""

    rho: np.ndarray
    range_m: float
    u_pr: float
    v_pr: float
    tpl: np.ndarray
    tpl_range_m: float
    bounds: tuple[float, float, float, float]
    out_status: str
    rate: np.ndarray | None = None
    alt: tuple = ()  # further (template, range) pairs: more database ones, then the memory
    memory_last: bool = False  # the last entry of alt is the remembered track template


def _detect_prepare(state: TrackState, frame: _Frame, name: str, target: TargetInput,
                    params: TrackerParams):
    """Hints, stripe and template for a detection: a _DetJob or a final (state, result)."""
    rho = _finite_rho(target.rho_n)
    if target.rho_n is not None and rho is None:
        return state, _none(frame, name, "lost", "nan_hint", "DET:nan_hint(rho_n)")
    if rho is None:
        return state, _none(frame, name, "lost", "no_hint", "DET:no_hint(rho_n)")
    range_m = _hint_range(target, rho)
    if not np.isfinite(range_m):
        return state, _none(frame, name, "lost", "nan_hint", "DET:nan_hint(range_m)")
    try:
        hint = predict_detection(rho, frame.C_nb, frame.C_bc, frame.camera)
    except ValueError as exc:
        return state, _none(frame, name, "lost", "nan_hint", f"DET:nan_hint({exc})",
                            range_m=range_m)
    u_pr, v_pr = float(hint.u_pr), float(hint.v_pr)
    if not hint.in_front:
        return state, _none(frame, name, "not_in_fov", "behind_camera", "DET:behind_camera",
                            u_pr, v_pr, range_m)
    H, W = frame.image.shape
    # Beyond the paper (det_widen): after failed searches of the paper's stripe, a taller one
    # (the autopilot's tilt error after a turn puts the target 50-270 px off the hinted row).
    W_v = params.W_v_det
    if params.det_widen > 1 and state.n_det_fail >= params.det_widen_after:
        W_v = int(round(params.det_widen * params.W_v_det))
    # (det_full_after: every row, wherever the hinted row is — after a turn it can lie
    # hundreds of px off, even off the image, with the target in view)
    every_row = params.det_full_after > 0 and state.n_det_fail >= params.det_full_after
    try:
        rows = stripe_rows((H - 1) / 2.0, H, H) if every_row else stripe_rows(v_pr, W_v, H)
    except ValueError:
        rows = None
    if rows is None or rows.empty:
        return state, _none(frame, name, "not_in_fov", "empty_stripe", "DET:empty_stripe",
                            u_pr, v_pr, range_m)
    # The hinted u is unreliable (heading error, Table 3: hundreds of px), so a failed
    # detection says "not in the field of view" only when the hinted row is off the image.
    out_status = "lost" if -0.5 <= v_pr <= H - 0.5 else "not_in_fov"
    sel = _select(target, range_m, params.det_templates)
    if sel is None:
        return state, _none(frame, name, out_status, "no_template_for_range",
                            f"DET:no_template_for_range({range_m:.1f} m)", u_pr, v_pr, range_m)
    (db_tpl, db_range), others = sel[0], sel[1:]
    tpl, tpl_range = _scaled(db_tpl, db_range, range_m, params)
    bounds = (0.0, W - 1.0, float(rows.v0), float(rows.v1 - 1))
    alt = tuple(_scaled(t, r, range_m, params) for t, r in others)
    if params.det_memory and state.memory is not None and np.isfinite(state.memory_range_m):
        alt = alt + (_scaled(state.memory, state.memory_range_m, range_m, params),)
    rate = _finite_vec(target.rho_n_rate)
    mem = bool(params.det_memory and state.memory is not None
               and np.isfinite(state.memory_range_m))
    return _DetJob(rho, range_m, u_pr, v_pr, tpl, tpl_range, bounds, out_status,
                   _ro(rate) if rate is not None else None, alt, mem)


def _det_match(frame: _Frame, job: _DetJob, params: TrackerParams, exclude=()):
    """Best stripe match over the job's templates: (MatchResult, job with that template, tag).

    The database template first; with ``det_memory`` also the last track's own template
    (this target as this camera saw it, scaled to the range), which after a short absence
    (a 360° turn) fits the target far better than a template from another flight. The
    higher γmax wins; both face the same threshold.
    """
    exp_wh = _expected_size(job.range_m, params, frame.camera)
    best = (_match(frame, job.tpl, job.bounds, params, exclude, exp_wh), job, "")
    n_db = len(job.alt) - int(bool(job.memory_last))
    for k, (tpl, tpl_range) in enumerate(job.alt):
        m = _match(frame, tpl, job.bounds, params, exclude, exp_wh)
        if m.ok and (not best[0].ok or m.score > best[0].score):
            tag = f":template{k + 2}" if k < n_db else ":memory"
            best = (m, replace(job, tpl=tpl, tpl_range_m=tpl_range), tag)
    if params.det_mf_confirm and params.tm_prefilter == "hat" and not (
            best[0].ok and best[0].score > params.tau_det):
        confirmed = _det_confirm(frame, best[1], params, exclude, exp_wh)
        if confirmed is not None:
            return confirmed, best[1], best[2] + ":mf_confirmed"
    return best


def _det_confirm(frame: _Frame, job: _DetJob, params: TrackerParams, exclude, exp_wh):
    """``det_mf_confirm``: a stripe peak the grey-level gate refused, confirmed by the MF.

    The gate (``tm_raw_min``) keeps dark skyline and terrain blobs out of the stripe, but it
    also refuses the target itself in front of terrain, where the database template (cut
    against sky) has a low grey-level NCC. Here the local-contrast peak of the stripe without
    the gate is accepted when (i) it passes τ_det, (ii) it is the only position of the stripe
    that does (``score2`` beyond one target size ≤ τ_det: a terrain band full of look-alikes
    is left alone), and (iii) the morphological filter of Section 4.2.2, run in a window of
    two target sizes around it, finds exactly one candidate, within ``det_mf_agree_px`` of
    the peak. Returns the peak's MatchResult, or None.
    """
    m = _match(frame, job.tpl, job.bounds, params, exclude, exp_wh, gate=False, window=False)
    if not (m.ok and m.score > params.tau_det and not m.at_image_border):
        return None
    if np.isfinite(m.score2) and m.score2 > params.tau_det:  # NaN: nothing else searched
        return None
    half_u = max(float(exp_wh[0]), 3.0)
    half_v = max(float(exp_wh[1]), 3.0)
    b = _mf_search(frame, (m.uv[0] - half_u, m.uv[0] + half_u, m.uv[1] - half_v,
                           m.uv[1] + half_v), exp_wh, job.tpl, params, exclude)
    if not b.ok or np.hypot(b.uv[0] - m.uv[0], b.uv[1] - m.uv[1]) > params.det_mf_agree_px:
        return None
    return m


def _detect_finish(state: TrackState, frame: _Frame, name: str, job: _DetJob, m: MatchResult,
                   params: TrackerParams, note: str = "", known_position: bool = False
                   ) -> tuple[TrackState, TrackResult]:
    """Accept or reject the chosen detection peak (decision point "Detection check").

    ``known_position``: the peak was searched only around a given position
    (:meth:`Tracker.start`), so ``det_attach_gamma`` does not apply — it refuses stripe peaks
    on clutter, and a start is told where the target is."""
    args = (job.u_pr, job.v_pr, job.range_m)
    if not m.ok or not m.score > params.tau_det or m.at_image_border:
        failed = replace(state, n_det_fail=state.n_det_fail + 1)  # a stripe searched in vain
        if not m.ok:
            reason = _match_reason(m)
            return failed, _none(frame, name, job.out_status, reason, f"DET:{reason}{note}",
                                 *args)
        if not m.score > params.tau_det:
            return failed, _none(frame, name, job.out_status, "below_threshold",
                                 f"DET:below_threshold({m.score:.3f}){note}", *args, m.score)
        return failed, _none(frame, name, job.out_status, "target_at_border",
                             f"DET:target_at_border({m.score:.3f}){note}", *args, m.score)
    # (det_attach_gamma: a peak not far above τ_det on the end of an extended structure — a
    # skyline bump, a ridge's tip — was clutter more often than the target; docs/vision.md
    # §8.0.17. A target touching the terrain matches its sky-cut template far below τ_det.)
    if params.det_attach_gamma > 0 and m.score < params.det_attach_gamma and not known_position:
        pol = params.polarity if params.polarity in ("dark", "bright") else \
            template_polarity(job.tpl)
        if pol in ("dark", "bright") and is_attached(frame.image, m.uv, pol,
                                                      params.mf_attach_reach_px,
                                                      frame.valid_mask):
            failed = replace(state, n_det_fail=state.n_det_fail + 1)
            return failed, _none(frame, name, job.out_status, "det_attached",
                                 f"DET:det_attached({m.score:.3f}){note}", *args, m.score)
    # Detected: the tracking template is cut from this image (paper Section 4.2, first line).
    tpl = job.tpl
    exp_wh = _expected_size(job.range_m, params, frame.camera)
    # No re-centring here: the database template is centred by construction, so the cut at
    # the detected position has not drifted, and the corner's own error would only add to it.
    upd, ref_cov = _cut_template(frame, m.uv, m.cov_uv, (tpl.shape[1], tpl.shape[0]), exp_wh,
                                 params, recenter=params.recenter_at_detection)
    src, src_range = (upd.template, job.range_m) if upd.ok else (tpl, job.tpl_range_m)
    ref_cov = ref_cov if upd.ok else _ZERO22
    # Where the re-centring corner sits relative to the detected reference point: later
    # re-centrings restore this offset (vision.template.update_template, ref_offset).
    corner_ref = (0.0, 0.0)
    if params.recenter in ("harris", "centroid") and params.recenter_keep_offset:  # a corner's offset
        off = corner_offset(frame.image, upd.center_uv if upd.ok else m.uv,
                            (tpl.shape[1], tpl.shape[0]), exp_wh, params.recenter,
                            params.recenter_max_px, frame.valid_mask)
        if off is not None and max(abs(off[0]), abs(off[1])) <= params.recenter_max_px:
            corner_ref = (float(off[0]), float(off[1]))
    detail = f"DET:ok({m.score:.3f}){note}" + ("" if upd.ok else f";UPD:{upd.reason}")
    res = _measurement(frame, name, "detected", "DET", m.uv, m.cov_uv, m.score, detail,
                       *args, upd.ok)
    new = TrackState(mode="track", template=src, template_range_m=src_range, template_src=src,
                     template_src_range_m=src_range, los_c=res.los_c, C_nb=_ro(frame.C_nb),
                     t=frame.t, rho_n=_ro(job.rho), range_m=job.range_m, n_fail=0,
                     n_upd=state.n_upd + int(upd.ok), template_cov=ref_cov,
                     rho_n_rate=job.rate, memory=state.memory,
                     memory_range_m=state.memory_range_m, corner_ref=corner_ref,
                     anchor=job.tpl, anchor_range_m=job.tpl_range_m,
                     ref_image=frame.image, ref_uv=(float(m.uv[0]), float(m.uv[1])))
    return new, res


def _detect(state: TrackState, frame: _Frame, name: str, target: TargetInput,
            params: TrackerParams, exclude=()) -> tuple[TrackState, TrackResult]:
    job = _detect_prepare(state, frame, name, target, params)
    if not isinstance(job, _DetJob):
        return job
    m, job, note = _det_match(frame, job, params, exclude)
    return _detect_finish(state, frame, name, job, m, params, note)


def _associate(jobs: dict[str, _DetJob], cands: dict[str, list[MatchResult]],
               anchors: list[np.ndarray], tol: float) -> dict[str, MatchResult]:
    """Assign stripe peaks to several targets detected in the same frame.

    The prediction error of eqs. (1)–(2) is dominated by the tracker's attitude error, which
    is common to every target: the image offset ``peak − prediction`` is nearly the same for
    all of them, while the targets' *relative* positions in the image are accurate. Each
    hypothesis for that common offset (taken from an already-tracked target — an anchor — or
    else from every candidate of every target) assigns to each target its candidate nearest
    to ``prediction + offset`` within ``tol`` px, each peak to one target at most. The
    hypothesis assigning the most targets, then with the highest total score, wins; a target
    that another equally complete hypothesis assigns to a different peak is left out.
    """
    if anchors:
        hyps = [np.median(np.array(anchors), axis=0)]
    else:
        hyps = [np.array([c.uv[0] - j.u_pr, c.uv[1] - j.v_pr])
                for name, j in jobs.items() for c in cands[name]]
    results: list[tuple[int, float, dict[str, MatchResult]]] = []
    for off in hyps:
        assign: dict[str, MatchResult] = {}
        used: list[tuple[float, float]] = []
        # Targets with fewer candidates choose first (they have less freedom).
        for name in sorted(jobs, key=lambda n: len(cands[n])):
            j = jobs[name]
            pu, pv = j.u_pr + off[0], j.v_pr + off[1]
            choice, dmin = None, tol
            for c in cands[name]:
                d = float(np.hypot(c.uv[0] - pu, c.uv[1] - pv))
                clash = any(np.hypot(c.uv[0] - a, c.uv[1] - b) < 1.0 for a, b in used)
                if d <= dmin and not clash:
                    choice, dmin = c, d
            if choice is not None:
                assign[name] = choice
                used.append(choice.uv)
        results.append((len(assign), float(sum(m.score for m in assign.values())), assign))
    if not results:
        return {}
    n_best = max(r[0] for r in results)
    if n_best == 0:
        return {}
    top = [r[2] for r in results if r[0] == n_best]
    chosen = max((r for r in results if r[0] == n_best), key=lambda r: r[1])[2]
    # Identities that another equally complete hypothesis assigns differently are ambiguous
    # (e.g. one visible target and two hints): better no measurement than a swapped one.
    out: dict[str, MatchResult] = {}
    for name, m in chosen.items():
        if all(name in a and np.hypot(a[name].uv[0] - m.uv[0], a[name].uv[1] - m.uv[1]) < 1.0
               for a in top):
            out[name] = m
    return out


# ------------------------------------------------------------------------------ tracking
def _ambiguity_resolved(m, u_pr: float, v_pr: float, params: TrackerParams,
                        steps: list) -> bool:
    """Whether an ambiguous TM-inside match (``score2`` also passes) may keep its best peak.

    Beyond the paper (``tm_resolve_margin``): the best peak is kept when it beats the rival by
    at least the margin *and* lies closer to the tracking prediction ``(u_pr, v_pr)``; both
    the template and the motion then point at the same peak. A rival nearly as good, or one
    the prediction favours, leaves the match ambiguous (the MF takes over). The caller asks
    only when the previous frame was measured: a prediction coasted over failed frames drifts
    by several pixels a frame and would favour whatever lies where it drifted.
    """
    if not params.tm_resolve_margin > 0:
        return False
    if not (np.isfinite(u_pr) and np.isfinite(v_pr) and np.isfinite(m.uv2[0])):
        return False
    if m.score - m.score2 < params.tm_resolve_margin:
        return False
    d1 = math.hypot(m.uv[0] - u_pr, m.uv[1] - v_pr)
    d2 = math.hypot(m.uv2[0] - u_pr, m.uv2[1] - v_pr)
    if not d1 < d2:
        return False
    steps.append(f"TM_IN:resolved({m.score:.3f}/{m.score2:.3f},{d1:.0f}<{d2:.0f}px)")
    return True


def _anchor_match(state: TrackState, frame: _Frame, bounds, range_m: float, exp_wh,
                  params: TrackerParams, exclude, steps: list, tpl, tpl_range, tpl_cov,
                  gamma: float, last_reason: str, method: str = "TM_IN"):
    """``tr_anchor``: match the track's first template where its own template failed.

    The template cut from the image follows the target's appearance but also carries the
    background it was cut on; after the target has crossed clutter (a tree line, a mast) it
    can fit neither the target nor the new background any more, and eq. (7) only renews it
    while it still matches. The template the track started with (the database template at
    the detection) is centred by construction and never drifts, so it is tried next, with
    the same threshold (``tau_tr_in`` in the window, ``tau_tr_out`` in the TM-outside
    search, where the grey-level gate applies as for any wide search). When it matches, the
    track's template is renewed there (not re-centred: the anchor's peak is its centre).

    Returns
    -------
    (result or None, tpl, tpl_range, tpl_cov, gamma, last_reason)
        ``result`` as :func:`_track` builds it; the working template and its reference
        covariance, replaced after a success; the best score seen; the failure reason.
    """
    tag = "TM_IN_ANCHOR" if method == "TM_IN" else "TM_OUT_ANCHOR"
    tau = params.tau_tr_in if method == "TM_IN" else params.tau_tr_out
    a_tpl, a_range = _scaled(state.anchor, state.anchor_range_m, range_m, params)
    m = _match(frame, a_tpl, bounds, params, exclude, exp_wh, gate=(method != "TM_IN"),
               window=(method == "TM_IN"))
    if not m.ok:
        r = _match_reason(m)
        steps.append(f"{tag}:{r}")
        return None, tpl, tpl_range, tpl_cov, gamma, r
    best = m.score if not np.isfinite(gamma) else max(gamma, m.score)
    if not m.score > tau:
        steps.append(f"{tag}:below_threshold({m.score:.3f})")
        return None, tpl, tpl_range, tpl_cov, best, "below_threshold"
    if m.at_image_border:
        steps.append(f"{tag}:target_at_border({m.score:.3f})")
        return None, tpl, tpl_range, tpl_cov, best, "target_at_border"
    if params.tm_unique and m.score2 > tau:
        steps.append(f"{tag}:tm_ambiguous({m.score:.3f}/{m.score2:.3f})")
        return None, tpl, tpl_range, tpl_cov, best, "tm_ambiguous"
    steps.append(f"{tag}:ok({m.score:.3f})")
    upd, ref_cov = _cut_template(frame, m.uv, m.cov_uv, (a_tpl.shape[1], a_tpl.shape[0]),
                                 exp_wh, params, recenter=False)
    steps.append("UPD:ok" if upd.ok else f"UPD:{upd.reason}")
    if upd.ok:
        src, src_range, tpl, tpl_range, tpl_cov = (upd.template, range_m, upd.template,
                                                   range_m, ref_cov)
    else:
        src, src_range, tpl, tpl_range, tpl_cov = a_tpl, a_range, a_tpl, a_range, _ZERO22
    # The anchor is centred by construction: no reference uncertainty to add.
    result = (method, m.uv, m.cov_uv, m.score, _NAN, bool(upd.ok), src, src_range)
    return result, tpl, tpl_range, tpl_cov, m.score, ""


def _mf_verify(state: TrackState, frame: _Frame, b, tpl, range_m: float, exp_wh,
               params: TrackerParams, exclude, steps: list):
    """``mf_verify_min``: keep a morphological candidate only if it looks like the target.

    The filter of Section 4.2.2 accepts any single compact blob of the window, and a blob
    taken for the target moves the track onto it: a lamp on a mast, a fitting, a bright
    knot of a tree line is then "found" again frame after frame (measured on a thermal-IR
    sequence: a tower lamp held the track for 20 frames). The blob is compared with what the
    target looks like — the track's template and its anchor (:func:`_anchor_match`), matched
    within ±2 px of the centroid — and refused (``mf_unverified``) when neither reaches
    ``mf_verify_min`` (a bar like the grey-level gate's ``tm_raw_min``, "resembles it at
    all": the thresholds τ would demand what TM-inside has just failed to find).

    Returns
    -------
    BlobResult
        ``b`` itself, or a copy with ``ok=False``, reason ``'mf_unverified'``.
    """
    u, v = float(b.uv[0]), float(b.uv[1])
    box = (u - 2.0, u + 2.0, v - 2.0, v + 2.0)
    best = -1.0
    cands = [tpl]
    if state.anchor is not None:
        cands.append(_scaled(state.anchor, state.anchor_range_m, range_m, params)[0])
    for t in cands:
        m = _match(frame, t, box, params, exclude, exp_wh, gate=False)
        if m.ok and np.isfinite(m.score):
            best = max(best, float(m.score))
    if best >= params.mf_verify_min:
        return b
    steps.append(f"MF_VERIFY:below({best:.3f})")
    return replace(b, ok=False, reason="mf_unverified")


def _mf_gate(b, u_pr: float, v_pr: float, params: TrackerParams, steps: list):
    """``mf_gate_px``: refuse a faint morphological candidate far from the prediction.

    The filter of Section 4.2.2 accepts the one compact blob of the 50×50 window wherever it
    lies in it, and a blob taken for the target moves the track there; over terrain, cloud
    edges and sun glare the filter finds clutter of the target's size just above its
    thresholds, and the next frames follow the clutter (chains of wrong MF fixes). The
    velocity-aided eq. (4) prediction is good to 5–8 px (1σ per axis on the simulated
    flights), so the target's blob lies near it; clutter is spread over the whole window.
    A blob farther than ``mf_gate_px`` from the prediction is therefore taken only if it is
    salient, its peak at least ``mf_gate_snr`` σ_BH above the background (a target in front
    of sky, seen after a fast manoeuvre); else it is refused (``mf_gated``) and TM-outside
    follows, as after any MF failure.

    Parameters
    ----------
    b : BlobResult
        The morphological filter's accepted candidate (``b.ok``): centroid ``uv``, px, and
        ``snr``, its peak above the background in σ_BH.
    u_pr, v_pr : float
        Tracking prediction (the window centre), px; NaN: no gate.
    params : TrackerParams
        ``mf_gate_px`` (px) and ``mf_gate_snr`` (σ_BH).
    steps : list of str
        The frame's ``detail`` steps; a refusal appends ``MF_GATE:far(<d>px/<snr>)``.

    Returns
    -------
    BlobResult
        ``b`` itself, or a copy with ``ok=False``, reason ``'mf_gated'``.
    """
    if not (np.isfinite(u_pr) and np.isfinite(v_pr)) or b.snr >= params.mf_gate_snr:
        return b
    d = float(np.hypot(b.uv[0] - u_pr, b.uv[1] - v_pr))
    if d <= params.mf_gate_px:
        return b
    steps.append(f"MF_GATE:far({d:.1f}px/{b.snr:.1f})")
    return replace(b, ok=False, reason="mf_gated")


def _mf_attach_gate(frame: _Frame, b, u_pr: float, v_pr: float, params: TrackerParams,
                    steps: list):
    """``mf_attach_px``: refuse a faint candidate off the prediction that is part of an
    extended structure (a skyline bump, a ridge's tip: :func:`vision.morphology.is_attached`).

    Nearly every wrong MF fix left after ``mf_gate_px`` was such a candidate, the target
    invisible in front of the terrain just below it (docs/vision.md §8.0.17; the figures are
    in :class:`vision.params.TrackerParams`).

    Parameters
    ----------
    frame : _Frame
    b : BlobResult
        The accepted candidate (``b.ok``): centroid ``uv``, px; ``snr``, σ_BH; ``polarity``.
    u_pr, v_pr : float
        Tracking prediction, px; NaN: no gate.
    params : TrackerParams
        ``mf_attach_px`` (px), ``mf_attach_snr`` (σ_BH), ``mf_attach_reach_px`` (px).
    steps : list of str
        The frame's ``detail`` steps; a refusal appends ``MF_ATTACH:far(<d>px/<snr>)``.

    Returns
    -------
    BlobResult
        ``b`` itself (within ``mf_attach_px``, at least ``mf_attach_snr``, or isolated), or a
        copy with ``ok=False``, reason ``'mf_attached'``; TM-outside follows.
    """
    if not (np.isfinite(u_pr) and np.isfinite(v_pr)) or b.snr >= params.mf_attach_snr:
        return b
    d = float(np.hypot(b.uv[0] - u_pr, b.uv[1] - v_pr))
    if d <= params.mf_attach_px:
        return b
    if b.polarity not in ("dark", "bright") or not is_attached(
            frame.image, b.uv, b.polarity, params.mf_attach_reach_px, frame.valid_mask):
        return b
    steps.append(f"MF_ATTACH:far({d:.1f}px/{b.snr:.1f})")
    return replace(b, ok=False, reason="mf_attached")


def _tm_gate(frame: _Frame, tpl: np.ndarray, m: MatchResult, u_pr: float, v_pr: float,
             exp_wh, params: TrackerParams, steps: list) -> bool:
    """``tm_gate_px``: refuse a far, non-distinct TM-inside match that is unlike the template
    in grey levels (beyond the paper).

    TM-inside matches local contrast (``tm_prefilter='hat'``) with no grey-level gate, so
    that the target is still found when the background behind it changes (a template cut
    against sky, the target now in front of cloud or terrain). The same freedom lets a
    template cut against sky fit a dark bump of a skyline (bright sky, cloud or a saturated
    sun-glare band above, terrain below) better than the target, 20–30 px away in the glare
    band, in a cloud or in front of the terrain below the skyline. Such a match is
    recognisable on three counts, each weak alone:

    * it lies farther than ``tm_gate_px`` from the velocity-aided eq. (4) prediction (the
      correct measurements: median 7.6 px, p95 18.4 px; the same radius as ``mf_gate_px``);
    * it is not distinct: the template slides along the skyline, so the best score beyond
      one target size from the maximum (``MatchResult.score2``, the ``tm_unique`` rival) is
      ≥ ``tm_gate_g2`` (wrong TM-inside matches on the tuning flights: 0.51–0.86, 87 % ≥ 0.6;
      correct ones: 16 % ≥ 0.6);
    * its grey levels do not resemble the template's: grey-level NCC (:func:`grey_ncc_at`)
      below ``tm_gate_raw``, the ``tm_raw_min`` test of the wide searches (the first wrong
      match of each run on the skyline: −0.39…0.37; of the 212 correct matches beyond 18 px
      from the prediction 202 had ≥ 0.5 — the other ten, the target in front of terrain or
      cloud with a template cut against sky, were distinct peaks, second score 0.43–0.69).

    On the 3915 TM-inside matches of the 18 tuning flights (ft1–ft3, seeds 7701–7706) the
    three together refuse 15 of the 31 wrong ones and 1 correct one (before the changed track
    histories).

    A match meeting all three is refused (reason ``tm_gated``, ``detail``
    ``TM_IN:tm_gated(γ);TM_GATE:far(<d>px/<grey NCC>)``) and the chain goes on to the MF and
    TM-outside, as after any TM-inside failure (``tm_gate_nofail``: the refusal does not
    count towards ``N_d``). No gate without a finite prediction or with grey-level matching
    (γ then is the grey-level NCC already). Within ``tm_gate_px`` only the near-tie check
    :func:`_tm_tie_gate` applies (``tm_tie_g2``).

    Returns True when the match is refused.
    """
    if not (np.isfinite(u_pr) and np.isfinite(v_pr)):
        return False
    d = float(np.hypot(m.uv[0] - u_pr, m.uv[1] - v_pr))
    if d <= params.tm_gate_px:
        if params.tm_tie_g2 > 0 and m.score2 >= params.tm_tie_g2:
            return _tm_tie_gate(frame, tpl, m, exp_wh, params, steps)
        return False
    if _tm_filter(tpl, exp_wh, params)[0] is None:
        return False
    if params.tm_gate_g2 > 0 and not m.score2 >= params.tm_gate_g2:
        return False
    raw = grey_ncc_at(frame.image, tpl, m.uv_int)
    if np.isfinite(raw) and raw >= params.tm_gate_raw:
        return False
    steps.append(f"TM_IN:tm_gated({m.score:.3f})")
    steps.append(f"TM_GATE:far({d:.1f}px/{raw:.3f})")
    return True


def _mf_search(frame: _Frame, bounds, exp_wh, tpl, params: TrackerParams, exclude=(),
               prefer_uv=None, prefer_px: float = 0.0, near_uv=None):
    """:func:`vision.morphology.morphological_detect` in ``bounds`` with the tracker's MF
    parameters (one place for the detection confirmation and the tracking chain);
    ``near_uv``: a registered prediction (``mf_near_px``)."""
    return morphological_detect(
        frame.image, bounds, exp_wh, n_bh=params.n_BH, polarity=params.polarity,
        template=tpl, stats=params.bh_stats, se_scale=params.se_scale,
        merge_px=params.mf_merge_px, min_blob_px=params.mf_min_blob_px,
        min_blob_frac=params.mf_min_blob_frac, max_blob_frac=params.mf_max_blob_frac,
        sigma_floor=params.bh_sigma_floor, valid_mask=frame.valid_mask,
        cov_scale=params.mf_cov_scale, cov_floor_px=params.mf_cov_floor_px,
        exclude=exclude, min_snr=params.mf_min_snr, hat_shape=params.hat_shape,
        prefer_uv=prefer_uv, prefer_px=prefer_px, split_frac=params.mf_split_frac,
        near_uv=near_uv, near_px=params.mf_near_px, near_snr=params.mf_near_snr)


def _mf_grey_pick(frame: _Frame, tpl, cands_uv, params: TrackerParams, steps: list):
    """``mf_grey_pick``: of several MF candidates, the only one whose grey levels resemble the
    track's template (beyond the paper).

    The MF's candidates are blobs of local contrast; a target flying just above a ridge or a
    cloud bank has rivals on the edge below it (a bump of the skyline: terrain where the
    template has sky). Returns the candidate's centroid when exactly one candidate has a
    grey-level NCC (:func:`grey_ncc_at`) of at least ``mf_grey_pick`` with the template,
    else None (``MF_PICK:grey(…)`` in the detail either way).
    """
    raws = [grey_ncc_at(frame.image, tpl, uv) for uv in cands_uv]
    ok = [i for i, r in enumerate(raws) if np.isfinite(r) and r >= params.mf_grey_pick]
    steps.append("MF_PICK:grey(" + "/".join(f"{r:.2f}" for r in raws) + ")")
    return cands_uv[ok[0]] if len(ok) == 1 else None


def _mf_dominant_pick(b, u_pr: float, v_pr: float, params: TrackerParams, steps: list):
    """``mf_dominant``: of several MF candidates, the one that outshines all the others near
    the prediction (beyond the paper).

    Returns the strongest candidate's centroid when its peak (``BlobResult.candidates_snr``)
    is at least ``mf_dominant`` times every other candidate's and it lies within
    ``mf_gate_px`` of the prediction ``(u_pr, v_pr)``, else None (``MF_PICK:dominant(…)`` in
    the detail when it returns one).
    """
    snr = b.candidates_snr
    if (len(snr) < 2 or len(snr) != len(b.candidates_uv)
            or not (np.isfinite(u_pr) and np.isfinite(v_pr))):
        return None
    k2, k1 = np.argsort(snr)[-2:]
    if not snr[k1] >= params.mf_dominant * max(snr[k2], 1e-9):
        return None
    uv = b.candidates_uv[k1]
    if params.mf_gate_px > 0 and math.hypot(uv[0] - u_pr, uv[1] - v_pr) > params.mf_gate_px:
        return None
    steps.append(f"MF_PICK:dominant({snr[k1]:.1f}/{snr[k2]:.1f})")
    return uv


def _tm_tie_gate(frame: _Frame, tpl, m: MatchResult, exp_wh, params: TrackerParams,
                 steps: list) -> bool:
    """``tm_tie_g2``: refuse a near TM-inside match whose rival is a near tie and, unlike
    the match, resembles the template in grey levels (beyond the paper).

    A target flying just above a ridge: the template (cut against sky) fits a dark bump of
    the skyline 12–15 px below it in local contrast as well as the target, and when the
    target's own peak dips just below τ_tr,in the bump is the unique match, within
    ``tm_gate_px`` of a prediction that is itself ~10 px off. In grey levels the two differ:
    the bump has terrain where the template has sky. Refused when the rival
    (``MatchResult.uv2``) scores ≥ ``tm_tie_g2`` and its grey-level NCC passes
    ``tm_gate_raw`` while the match's does not (``TM_GATE:tie(<grey NCC>/<rival's>)``).
    """
    grey = _grey_points_at_rival(frame, tpl, m, exp_wh, params)
    if grey is None:
        return False
    steps.append(f"TM_IN:tm_gated({m.score:.3f})")
    steps.append(f"TM_GATE:tie({grey[0]:.3f}/{grey[1]:.3f})")
    return True


def _grey_points_at_rival(frame: _Frame, tpl, m: MatchResult, exp_wh,
                          params: TrackerParams) -> tuple[float, float] | None:
    """The grey-level NCCs ``(match, rival)`` (:func:`grey_ncc_at`) when the match's is below
    ``tm_gate_raw`` and its ``tm_unique`` rival's passes it, else None; None too without a
    rival position or when γ is a grey-level NCC already (no local-contrast prefilter)."""
    if _tm_filter(tpl, exp_wh, params)[0] is None or not np.all(np.isfinite(m.uv2)):
        return None
    raw = grey_ncc_at(frame.image, tpl, m.uv_int)
    if not (np.isfinite(raw) and raw < params.tm_gate_raw):
        return None
    raw2 = grey_ncc_at(frame.image, tpl, m.uv2)
    if not (np.isfinite(raw2) and raw2 >= params.tm_gate_raw):
        return None
    return raw, raw2


def _grey_rival(frame: _Frame, tpl, m: MatchResult, u_pr: float, v_pr: float, exp_wh,
                params: TrackerParams, steps: list):
    """``tm_rival_px``: the ``tm_unique`` rival of a refused TM-inside match, when the grey
    levels point at it and not at the match (beyond the paper).

    A target just above a ridge: the template, matched in local contrast, fits a bump of the
    skyline below it about as well as the target — the match is ``tm_ambiguous``, or refused
    by :func:`_tm_gate` (beyond ``tm_gate_px``, or the near tie of :func:`_tm_tie_gate`) — and
    the MF finds both (``mf_ambiguous``). In grey levels they differ: the bump has terrain
    where the template has sky. Returns the rival's position ``(u, v)`` when it lies within
    ``tm_gate_px`` of the prediction, its grey-level NCC (:func:`grey_ncc_at`) is
    ≥ ``tm_gate_raw`` and the match's is below it, else None (``TM_RIVAL:(<match's grey
    NCC>/<rival's>)`` in the detail when it returns a position). The caller hands the position
    to the MF as the candidate to keep (``prefer_uv``, radius ``tm_rival_px``).
    """
    if not (np.isfinite(u_pr) and np.isfinite(v_pr) and np.all(np.isfinite(m.uv2))):
        return None
    if math.hypot(m.uv2[0] - u_pr, m.uv2[1] - v_pr) > params.tm_gate_px:
        return None
    grey = _grey_points_at_rival(frame, tpl, m, exp_wh, params)
    if grey is None:
        return None
    steps.append(f"TM_RIVAL:({grey[0]:.2f}/{grey[1]:.2f})")
    return (float(m.uv2[0]), float(m.uv2[1]))


def _window(hint, u_pr: float, v_pr: float, params: TrackerParams, W: int, H: int):
    """The tracking window's bounds (template-centre positions) around the prediction, or
    None (no hint, behind the camera, off the image)."""
    if hint is None or not hint.in_front:
        return None
    try:
        box = window_box(u_pr, v_pr, params.W_u_tr, params.W_v_tr, W, H)
    except ValueError:  # a non-finite projection (extreme distortion): no window
        return None
    if box.empty:
        return None
    return (float(box.u0), float(box.u1 - 1), float(box.v0), float(box.v1 - 1))


def _carried(state: TrackState, hint, u_pr: float, v_pr: float, in_image: bool, dt: float,
             carry: float, cam: PinholeCamera, reg: bool = False):
    """The prediction plus the carried innovation rate (``tr_innov_carry``, or
    ``reg_innov_carry`` for a registered prediction): (u, v, in_image)."""
    moved = reg
    if carry > 0 and np.isfinite(dt) and dt > 0:
        # beyond the paper: the part of the target's image motion that eq. (4) left
        # unexplained at the last measurement (autopilot attitude-rate error, relative
        # motion; for a registered prediction the background's parallax and drift) persists
        # over seconds; carry a fraction of its rate
        ru, rv = _carried_rate(state.innov_rate, state.innov_rate_prev)
        u_pr += carry * ru * dt
        v_pr += carry * rv * dt
        moved = True
    if moved:  # the prediction is no longer eq. (4)'s: is it still in the image?
        in_image = bool(hint.in_front) and bool(cam.in_image(np.array([u_pr, v_pr])))
    return u_pr, v_pr, in_image


def _tm_inside(state: TrackState, frame: _Frame, bounds, tpl, tpl_range, tpl_cov, u_pr: float,
               v_pr: float, exp_wh, range_m: float, params: TrackerParams, exclude, steps: list):
    """TM-inside in the tracking window, with its checks and the eq. (7) update.

    Returns ``(m, result, gamma_in, last_score, last_reason, structural, tm_gated, tpl,
    tpl_range, tpl_cov)``: the match (None without a window), the measurement tuple of
    :func:`_track` or None, TM-inside's γ (NaN if none), the last score and failure reason,
    a structural reason (``''`` if none), whether the gate refused it, and the template
    (renewed on an update).
    """
    m, result, gamma_in, last_score, last_reason, structural, tm_gated = (
        None, None, _NAN, _NAN, "", "", False)
    if bounds is None:
        return (m, result, gamma_in, last_score, last_reason, structural, tm_gated, tpl,
                tpl_range, tpl_cov)
    # ---- TM inside the window
    # No grey-level gate inside the window: the gate controls false alarms of the wide
    # searches, and a template cut from the image carries its background, whose change
    # would lower the grey-level NCC of the true target there.
    m = _match(frame, tpl, bounds, params, exclude, exp_wh, gate=False)
    if m.ok:
        gamma_in = last_score = m.score
    if not m.ok:
        r = _match_reason(m)
        steps.append(f"TM_IN:{r}")
        if r in _STRUCTURAL:
            structural = structural or r
        last_reason = r
    elif not m.score > params.tau_tr_in:
        steps.append(f"TM_IN:below_threshold({m.score:.3f})")
        last_reason = "below_threshold"
    elif m.at_image_border:
        steps.append(f"TM_IN:target_at_border({m.score:.3f})")
        structural = structural or "target_at_border"
    elif (params.tm_unique and m.score2 > params.tau_tr_in
          and not (state.n_fail == 0 and _ambiguity_resolved(m, u_pr, v_pr, params, steps))):
        # A second position, beyond the main lobe, also passes: the template fits a ridge
        # (the horizon, a cloud edge) or a look-alike as well as the target. The MF's own
        # rule ("exactly one candidate") applied to the NCC.
        steps.append(f"TM_IN:tm_ambiguous({m.score:.3f}/{m.score2:.3f})")
        last_reason = "tm_ambiguous"
    elif params.tm_gate_px > 0 and _tm_gate(frame, tpl, m, u_pr, v_pr, exp_wh, params,
                                            steps):
        # Beyond the paper: far from the prediction and unlike the template in grey levels.
        last_reason = "tm_gated"
        tm_gated = True
    else:
        steps.append(f"TM_IN:ok({m.score:.3f})")
        updated = False
        new_src, new_src_range = state.template_src, state.template_src_range_m
        cov = m.cov_uv + state.template_cov
        if should_update(m.score, params.tau_tr_in, params.tau_upd):
            cut_uv, cut_cov = m.uv, cov
            if params.recenter == "anchor":
                cut_uv, cut_cov, note = _anchor_recenter(state, frame, m.uv, cov, range_m,
                                                         exp_wh, params, exclude)
                steps.append(note)
            upd, ref_cov = _cut_template(frame, cut_uv, cut_cov,
                                         (tpl.shape[1], tpl.shape[0]), exp_wh, params,
                                         ref_offset=state.corner_ref)
            if upd.ok and params.tm_unique:
                upd = _distinct_update(frame, upd, bounds, params, exclude, exp_wh)
            steps.append("UPD:ok" if upd.ok else f"UPD:{upd.reason}")
            if upd.ok:
                updated = True
                new_src, new_src_range = upd.template, range_m
                tpl, tpl_range = upd.template, range_m
                tpl_cov = ref_cov
        result = ("TM_IN", m.uv, cov, m.score, _NAN, updated, new_src, new_src_range)
    return (m, result, gamma_in, last_score, last_reason, structural, tm_gated, tpl,
            tpl_range, tpl_cov)


def _track(state: TrackState, frame: _Frame, name: str, target: TargetInput,
           params: TrackerParams, exclude=()) -> tuple[TrackState, TrackResult]:
    steps: list[str] = []
    structural = ""
    last_reason = ""
    mf_reason = ""
    last_score = _NAN
    rho = _finite_rho(target.rho_n)
    range_hint = _hint_range(target, rho)
    range_m = range_hint if np.isfinite(range_hint) else state.range_m
    cam = frame.camera
    H, W = frame.image.shape
    u_pr = v_pr = _NAN
    in_image = False
    hint = None
    rate_now = _finite_vec(target.rho_n_rate)
    try:
        kw = {}
        dt = frame.t - state.t
        if params.tr_relative_motion and state.rho_n is not None and np.isfinite(dt) and dt > 0:
            rate = None
            if rate_now is not None:
                # Trapezoidal mean of the relative velocity over the interval.
                rate = rate_now if state.rho_n_rate is None else 0.5 * (rate_now +
                                                                        state.rho_n_rate)
            elif rho is not None:
                rate = (rho - state.rho_n) / dt
            if rate is not None:
                kw = dict(rho_n_rate=rate, dt=dt, range_m=float(np.linalg.norm(state.rho_n)))
                if params.tr_rel_align:
                    kw["rho_n_prev"] = state.rho_n
        hint = predict_tracking(state.los_c, state.C_nb, frame.C_nb, frame.C_bc, cam, **kw)
    except ValueError as exc:
        structural = "nan_hint"
        steps.append(f"PRED:nan_hint({exc})")
    u_eq4 = v_eq4 = _NAN
    dt_prev = frame.t - state.t
    registered = None
    if hint is not None:
        u_pr, v_pr, in_image = float(hint.u_pr), float(hint.v_pr), bool(hint.in_image)
        u_eq4, v_eq4 = u_pr, v_pr
        u_pr, v_pr, in_image = _carried(state, hint, u_pr, v_pr, in_image, dt_prev,
                                        params.tr_innov_carry, cam)

    # Working template at the current range (rescaled from the source, never cumulatively).
    tpl, tpl_range = state.template, state.template_range_m
    if (params.scale_adapt and np.isfinite(range_m)
            and abs(tpl_range / range_m - 1.0) > params.scale_tol):
        tpl, tpl_range = _scaled(state.template_src, state.template_src_range_m, range_m, params)
    exp_wh = _expected_size(range_m, params, cam)

    can_register = (params.tr_register and hint is not None and hint.in_front
                    and state.ref_image is not None)
    if can_register and params.reg_always:
        registered = _register(state, frame, params, steps)
        if registered is not None:
            u_eq4, v_eq4 = u_eq4 + registered.du, v_eq4 + registered.dv
            u_pr, v_pr, in_image = _carried(state, hint, u_eq4, v_eq4, in_image, dt_prev,
                                            params.reg_innov_carry, cam, reg=True)
    bounds = _window(hint, u_pr, v_pr, params, W, H)
    if hint is not None and bounds is None:
        structural = structural or "window_outside_image"
        steps.append("TM_IN:window_outside_image;MF:window_outside_image")

    tpl_cov = state.template_cov
    m, result, gamma_in, last_score, last_reason, tm_struct, tm_gated, tpl, tpl_range, tpl_cov = (
        _tm_inside(state, frame, bounds, tpl, tpl_range, tpl_cov, u_pr, v_pr, exp_wh, range_m,
                   params, exclude, steps))
    if result is None and can_register and not params.reg_always:
        # ---- beyond the paper (tr_register): TM-inside failed in the eq. (4) window; the
        #      autopilot's attitude-change error measured on the background around the
        #      target (vision.registration) moves the window, and TM-inside tries again
        registered = _register(state, frame, params, steps)
        if registered is not None:
            u_reg, v_reg = u_eq4 + registered.du, v_eq4 + registered.dv
            u_eq4, v_eq4 = u_reg, v_reg  # the innovations are now the registered ones'
            u_new, v_new, in_image = _carried(state, hint, u_reg, v_reg, in_image, dt_prev,
                                              params.reg_innov_carry, cam, reg=True)
            moved = math.hypot(u_new - u_pr, v_new - v_pr) >= 1.0
            u_pr, v_pr = u_new, v_new
            if moved:
                b_new = _window(hint, u_pr, v_pr, params, W, H)
                if b_new is not None:
                    if bounds is None and structural == "window_outside_image":
                        structural = ""
                    bounds = b_new
                    (m, result, gamma_in, last_score, last_reason, tm_struct, tm_gated, tpl,
                     tpl_range, tpl_cov) = _tm_inside(state, frame, bounds, tpl, tpl_range,
                                                      tpl_cov, u_pr, v_pr, exp_wh, range_m,
                                                      params, exclude, steps)
    structural = structural or tm_struct
    rival = None  # tm_rival_px: the grey-level-consistent rival of a refused match
    if bounds is not None:
        # ---- beyond the paper (tm_rival_px): a refused match whose rival the grey levels
        #      point at, on a fresh prediction (as tm_resolve_margin)
        if (params.tm_rival_px > 0 and state.n_fail == 0
                and last_reason in ("tm_ambiguous", "tm_gated")):
            rival = _grey_rival(frame, tpl, m, u_pr, v_pr, exp_wh, params, steps)
        # ---- beyond the paper (tr_anchor): the track's first template in the same window
        if (result is None and not structural and params.tr_anchor
                and state.anchor is not None):
            result, tpl, tpl_range, tpl_cov, gamma_in, last_reason = _anchor_match(
                state, frame, bounds, range_m, exp_wh, params, exclude, steps, tpl, tpl_range,
                tpl_cov, gamma_in, last_reason)
            last_score = gamma_in if np.isfinite(gamma_in) else last_score
        # ---- morphological filtering in the same window
        if result is None:
            # Beyond the paper (mf_tm_agree_px): a TM-inside peak that missed τ_tr,in but is
            # not far below it picks one of several MF blobs, when exactly one lies on it.
            prefer, prefer_px = None, params.mf_tm_agree_px
            if (m.ok and last_reason == "below_threshold" and not m.at_image_border
                    and m.score >= params.mf_tm_agree_min):
                prefer = m.uv
            elif rival is not None:
                prefer, prefer_px = rival, params.tm_rival_px
            # (mf_near_px: where a registered prediction puts the target, a fainter blob)
            # (only on a track last measured by its template, or the MF once since: a chain of
            # MF fixes near a registered prediction follows a static clutter blob as well, since
            # the registration moves the prediction with the background the blob is part of)
            near = ((u_pr, v_pr) if registered is not None and params.mf_near_px > 0
                    and state.n_mf <= params.mf_near_chain else None)
            b = _mf_search(frame, bounds, exp_wh, tpl, params, exclude, prefer, prefer_px, near)
            # (mf_grey_pick: only on a fresh prediction, the previous frame measured, as
            # tm_resolve_margin: a coasting track's window holds clutter more often.)
            if (not b.ok and b.reason == "mf_ambiguous" and params.mf_grey_pick > 0
                    and state.n_fail == 0):
                pick = _mf_grey_pick(frame, tpl, b.candidates_uv, params, steps)
                if pick is not None:
                    # The same search again, keeping the picked candidate (its centroid is
                    # the one just computed: 0.5 px is only a tolerance).
                    b = _mf_search(frame, bounds, exp_wh, tpl, params, exclude, pick, 0.5, near)
            if (not b.ok and b.reason == "mf_ambiguous" and params.mf_dominant > 0
                    and state.n_fail == 0):
                pick = _mf_dominant_pick(b, u_pr, v_pr, params, steps)
                if pick is not None:
                    b = _mf_search(frame, bounds, exp_wh, tpl, params, exclude, pick, 0.5, near)
            if b.ok and params.mf_gate_px > 0:
                b = _mf_gate(b, u_pr, v_pr, params, steps)
            if b.ok and params.mf_attach_px > 0:
                b = _mf_attach_gate(frame, b, u_pr, v_pr, params, steps)
            # (mf_chain_gamma: after MF fixes in a row, the template must fit somewhere in
            # the window; an ambiguous or gated TM-inside match says nothing of where the
            # target is, a rival the grey levels pointed at, tm_rival_px, is evidence.)
            g_conf = gamma_in if last_reason == "below_threshold" else _NAN
            if (b.ok and params.mf_chain_gamma > 0 and state.n_mf >= params.mf_chain_n
                    and rival is None
                    and not (np.isfinite(g_conf) and g_conf >= params.mf_chain_gamma)):
                steps.append(f"MF_CHAIN:unconfirmed({state.n_mf},{gamma_in:.3f})"
                             f"@({b.uv[0]:.1f}/{b.uv[1]:.1f})")
                b = replace(b, ok=False, reason="mf_unconfirmed")
            # (mf_verify_snr: a blob salient enough is taken without the resemblance test.)
            if b.ok and params.mf_verify_min > -1.0 and (params.mf_verify_snr <= 0
                                                          or b.snr < params.mf_verify_snr):
                b = _mf_verify(state, frame, b, tpl, range_m, exp_wh, params, exclude, steps)
            if b.ok:
                if b.near:
                    steps.append("MF_NEAR")
                steps.append(f"MF:ok({b.polarity},{b.snr:.1f})")
                updated = False
                new_src, new_src_range = state.template_src, state.template_src_range_m
                if params.upd_after_mf:
                    # Beyond the paper: the template failed here (TM-inside below threshold)
                    # while the target was found, so the appearance or the background has
                    # changed: renew the template at the blob, or TM-inside stays blind.
                    upd, ref_cov = _cut_template(frame, b.uv, b.cov_uv,
                                                 (tpl.shape[1], tpl.shape[0]), exp_wh, params,
                                                 ref_offset=state.corner_ref)
                    steps.append("UPD:ok" if upd.ok else f"UPD:{upd.reason}")
                    if upd.ok:
                        updated = True
                        new_src, new_src_range = upd.template, range_m
                        tpl, tpl_range = upd.template, range_m
                        tpl_cov = ref_cov
                cov_mf = b.cov_uv
                if b.near and params.mf_near_cov_px > 0:
                    # a faint or contested blob taken for being where the registered
                    # prediction is: 5 % of them were clutter 10+ px off, and the right ones
                    # are 1.3 px RMS off against a 0.6 px centroid σ (docs/vision.md §8.0.15)
                    cov_mf = cov_mf + params.mf_near_cov_px ** 2 * np.eye(2)
                result = ("MF", b.uv, cov_mf, gamma_in, b.snr, updated, new_src,
                          new_src_range)
            else:
                r = b.reason or "mf_none"
                steps.append(f"MF:{r}({b.n_candidates})" if r == "mf_ambiguous" else f"MF:{r}")
                if r in _STRUCTURAL or r == "region_outside_image":
                    r = "window_outside_image" if r == "region_outside_image" else r
                    structural = structural or r
                mf_reason = r
    # ---- TM over the whole image; not when the prediction has left the image by more than
    #      half a window (unless tm_out_outside_fov): after an accurate attitude change the
    #      target is then out of the field of view (a 360° turn), and a match could only be
    #      a false alarm.
    left_fov = hint is not None and bounds is None and not params.tm_out_outside_fov
    if result is None and left_fov:
        steps.append("TM_OUT:skipped(prediction_outside_image)")
    out_bounds = None  # the whole image (paper)
    if params.W_out_scale > 0 and hint is not None and hint.in_front:
        # Beyond the paper: a larger window around the prediction instead of the whole image.
        try:
            box = window_box(u_pr, v_pr, int(round(params.W_out_scale * params.W_u_tr)),
                             int(round(params.W_out_scale * params.W_v_tr)), W, H)
        except ValueError:
            box = None
        if box is not None and not box.empty:
            out_bounds = (float(box.u0), float(box.u1 - 1), float(box.v0), float(box.v1 - 1))
    if result is None and not left_fov:
        m = _match(frame, tpl, out_bounds, params, exclude, exp_wh)
        if not m.ok:
            r = _match_reason(m)
            steps.append(f"TM_OUT:{r}")
            last_reason = r
        else:
            last_score = m.score
            if not m.score > params.tau_tr_out:
                steps.append(f"TM_OUT:below_threshold({m.score:.3f})")
                last_reason = "below_threshold"
            elif m.at_image_border:
                steps.append(f"TM_OUT:target_at_border({m.score:.3f})")
                last_reason = "target_at_border"
            elif params.tm_unique and m.score2 > params.tau_tr_out:
                steps.append(f"TM_OUT:tm_ambiguous({m.score:.3f}/{m.score2:.3f})")
                last_reason = "tm_ambiguous"
            elif (registered is not None and params.tm_out_reg_px > 0
                  and (d_px := math.hypot(m.uv[0] - u_pr, m.uv[1] - v_pr)) > params.tm_out_reg_px):
                # (tm_out_reg_px: a registered prediction is good to a few px; a match that
                # far from it was, on terrain, mostly clutter — docs/vision.md §8.0.16)
                steps.append(f"TM_OUT:tm_gated({m.score:.3f});TM_GATE:far_registered({d_px:.1f}px)")
                last_reason = "tm_gated"
            else:
                steps.append(f"TM_OUT:ok({m.score:.3f})")
                result = ("TM_OUT", m.uv, m.cov_uv + state.template_cov, m.score, _NAN, False,
                          state.template_src, state.template_src_range_m)
    if result is None and not left_fov and params.tr_anchor and state.anchor is not None:
        result, tpl, tpl_range, tpl_cov, a_score, a_reason = _anchor_match(
            state, frame, out_bounds, range_m, exp_wh, params, exclude, steps, tpl, tpl_range,
            tpl_cov, _NAN, last_reason, "TM_OUT")
        if result is None and a_reason:
            last_reason = a_reason
        if np.isfinite(a_score):
            last_score = a_score if not np.isfinite(last_score) else max(last_score, a_score)

    n_lock = 0
    if result is not None and registered is not None and params.reg_lock_px > 0:
        n_lock = _lock_test(state, frame, params, hint, registered, result[1], result[2], exp_wh,
                            steps)
        if n_lock >= params.reg_lock_n:
            return _deleted(state, params, state.memory, state.memory_range_m), _none(
                frame, name, "lost", "background_lock",
                ";".join(steps) + ";TRACK_DELETED(lock)", u_pr, v_pr, range_m,
                float(result[3]) if np.isfinite(result[3]) else _NAN)
    detail = ";".join(steps)
    if result is not None:
        method, uv, cov, score, snr, updated, src, src_range = result
        res = _measurement(frame, name, "tracked", method, uv, cov, score, detail, u_pr, v_pr,
                           range_m, updated, snr)
        new = replace(state, template=tpl, template_range_m=tpl_range, template_src=src,
                      template_src_range_m=src_range, los_c=res.los_c, C_nb=_ro(frame.C_nb),
                      t=frame.t, rho_n=_ro(rho) if rho is not None else state.rho_n,
                      range_m=range_m, n_fail=0, n_upd=state.n_upd + int(updated),
                      template_cov=tpl_cov,
                      rho_n_rate=_ro(rate_now) if rate_now is not None else None,
                      n_mf=state.n_mf + 1 if method == "MF" else 0, n_lock=n_lock,
                      ref_image=frame.image, ref_uv=(float(uv[0]), float(uv[1])),
                      **_innov_update(state, method, uv, u_eq4, v_eq4, dt_prev))
        return new, res
    reason = structural or mf_reason or last_reason or "below_threshold"
    return _fail(state, frame, name, params, reason,
                 detail, u_pr, v_pr, range_m, last_score, in_image, tpl, tpl_range,
                 count=not (tm_gated and params.tm_gate_nofail))


def _refused(failed: TrackResult, found: TrackResult) -> TrackResult:
    """A failure that keeps the refused candidate: an association refusal (``assoc_other_target``)
    is no measurement of this target, but the blob or peak is real and some other target's —
    a navigation filter that knows every target's direction better than the hints can still
    attribute it (:func:`coopnav.estimation.chief.build_los`). ``status`` stays ``lost``, so
    the paper's metrics and every reader of measurements ignore it."""
    return replace(failed, u=found.u, v=found.v, los_c=found.los_c, cov_uv=found.cov_uv, cov_los=found.cov_los)


def _innov_rate(uv, u_eq4: float, v_eq4: float, dt: float) -> tuple[float, float]:
    """Image rate of the measurement's offset from the eq. (4) prediction, px/s (0 without)."""
    du, dv = float(uv[0]) - u_eq4, float(uv[1]) - v_eq4
    if not (np.isfinite(du) and np.isfinite(dv) and np.isfinite(dt) and dt > 0):
        return (0.0, 0.0)
    return (du / dt, dv / dt)


def _innov_update(state: TrackState, method: str, uv, u_eq4: float, v_eq4: float, dt: float) -> dict:
    """The track's innovation rates after a measurement (``tr_innov_carry``): a template match
    (TM-inside, TM-outside) pushes its rate, a morphological fix clears both (its blob may be
    clutter; most wrong measurements were such fixes)."""
    if method not in ("TM_IN", "TM_OUT"):
        return {"innov_rate": (0.0, 0.0), "innov_rate_prev": (0.0, 0.0)}
    return {"innov_rate": _innov_rate(uv, u_eq4, v_eq4, dt), "innov_rate_prev": state.innov_rate}


class _Registered(NamedTuple):
    """A background registration of the tracking prediction (:func:`_register`), px."""

    du: float  # the correction added to eq. (4)
    dv: float
    u_bg: float  # where the attitude change alone moves the last measurement's pixel
    v_bg: float
    cov: np.ndarray  # (2, 2) posterior covariance of (du, dv), px²
    score: float  # the patch's peak NCC


def _registration(state: TrackState, frame: _Frame, params: TrackerParams,
                  hole_wh=(0, 0)) -> tuple[_Registered | None, str]:
    """Register the background under the last measurement in this frame.

    The background's predicted position is eq. (4) without the relative motion: where the
    attitude change alone moves the pixel of the last measurement (the reference frame's
    ``ref_uv``); what the image says about the error of that change applies to the target.

    Parameters
    ----------
    state : TrackState
        The track (``ref_image``, ``ref_uv``, ``los_c``, ``C_nb`` of the last measurement).
    frame : _Frame
    params : TrackerParams
    hole_wh : (int, int)
        A rectangle at the patch's centre left out, px (``register_background``).

    Returns
    -------
    (_Registered or None, str)
        The registration, or None and the reason (``''`` when no prediction was possible).
    """
    try:
        bg = predict_tracking(state.los_c, state.C_nb, frame.C_nb, frame.C_bc, frame.camera)
    except ValueError:
        return None, ""
    if not bg.in_front:
        return None, ""
    reg = register_background(
        state.ref_image, frame.image, state.ref_uv, (float(bg.u_pr), float(bg.v_pr)),
        patch_wh=(params.reg_patch_w, params.reg_patch_h), radius_px=params.reg_radius_px,
        prior_sigma_px=params.reg_prior_px, min_score=params.reg_min_score,
        valid_mask=frame.valid_mask, hole_wh=hole_wh)
    if not reg.ok:
        return None, str(reg.reason)
    return _Registered(float(reg.shift[0]), float(reg.shift[1]), float(bg.u_pr),
                       float(bg.v_pr), reg.cov, float(reg.score)), ""


def _register(state: TrackState, frame: _Frame, params: TrackerParams, steps: list):
    """``tr_register``: the correction of the tracking prediction measured on the background
    (:func:`vision.registration.register_background`), a :class:`_Registered` (px), or None
    (``REG:…`` in ``steps``)."""
    reg, reason = _registration(state, frame, params)
    if reg is None:
        if reason:
            steps.append(f"REG:{reason}")
        return None
    steps.append(f"REG:ok({reg.score:.3f},{reg.du:+.1f},{reg.dv:+.1f})")
    return reg


def _lock_test(state: TrackState, frame: _Frame, params: TrackerParams, hint,
               registered: _Registered, uv, cov_uv, exp_wh, steps: list) -> int:
    """``reg_lock_px``: is this measurement on the background rather than on the target?

    The measurement sits where the background under the last one went although the hinted
    relative motion moved the target off it: the track follows clutter of the background (the
    registration moves the prediction with it, and the innovation carry learns the rest).
    Two hypotheses for the measurement, weighed with the registration's, the measurement's and
    ``reg_lock_sigma_px`` of covariance: on the background point (clutter), or on that point
    plus the hinted relative motion (the target). ``REG_LOCK(n:glued/rel)`` in ``steps``.

    Parameters
    ----------
    state : TrackState
    frame : _Frame
    params : TrackerParams
    hint : TrackingHint
        Eq. (4) with the relative velocity (``tr_relative_motion``), not carried.
    registered : _Registered
        This frame's registration of the prediction.
    uv : array_like, shape (2,)
        The measurement, px.
    cov_uv : array_like, shape (2, 2)
        Its covariance, px².
    exp_wh : (float, float)
        Expected target size, px (the hole is three of it, at least 9 px).
    steps : list of str
        The frame's detail, appended to.

    Returns
    -------
    int
        The track's count of clutter measurements in a row, this one included (0: not
        clutter, or not testable: hinted motion below ``reg_lock_min_px``, registration
        without the target refused). The count runs over the track's measurements; frames
        without one between two clutter measurements do not reset it.
    """
    # the hinted relative motion: eq. (4) with the velocity minus eq. (4) without it
    rel_uv_px = np.array([float(hint.u_pr) - registered.u_bg, float(hint.v_pr) - registered.v_bg])
    rel_px = float(np.hypot(*rel_uv_px))
    if not rel_px >= params.reg_lock_min_px:
        return 0
    # the background without the target (on a flat sky the target is the patch's only
    # structure, and the ordinary registration followed it)
    hole = (max(int(math.ceil(3 * exp_wh[0])), 9), max(int(math.ceil(3 * exp_wh[1])), 9))
    bg, _ = _registration(state, frame, params, hole)
    if bg is None:
        return 0
    S = bg.cov + np.asarray(cov_uv, float) + params.reg_lock_sigma_px ** 2 * np.eye(2)
    Si = np.linalg.inv(S)
    e_lock = np.array([float(uv[0]) - (bg.u_bg + bg.du), float(uv[1]) - (bg.v_bg + bg.dv)])
    e_tgt = e_lock - rel_uv_px
    glued_px = float(np.hypot(*e_lock))
    if not (float(e_lock @ Si @ e_lock) <= _CHI2_2_95 and float(e_tgt @ Si @ e_tgt) >= _CHI2_2_999
            and glued_px <= params.reg_lock_px):
        return 0
    n = state.n_lock + 1
    steps.append(f"REG_LOCK({n}:{glued_px:.1f}/{rel_px:.1f})")
    return n


def _deleted(state: TrackState, params: TrackerParams, memory, memory_range_m) -> TrackState:
    """The state after a track deletion: only the update count and the remembered template
    (``det_memory``) survive; with ``det_widen_deleted`` the deletion leaves
    ``det_widen_after`` failed searches behind, so that the next detection already searches
    the taller stripe."""
    return TrackState(n_upd=state.n_upd, memory=memory, memory_range_m=memory_range_m,
                      n_det_fail=params.det_widen_after if params.det_widen_deleted else 0)


def _carried_rate(last: tuple, prev: tuple) -> tuple[float, float]:
    """Per axis, the rate the last two template matches agree on: the smaller one when they
    have the same sign, else 0 — a drift persists, a one-frame glitch of the attitude hint
    (one large rate after a small one) is not carried."""
    out = []
    for a, b in zip(last, prev):
        out.append(math.copysign(min(abs(a), abs(b)), a) if a * b > 0 else 0.0)
    return out[0], out[1]


def _fail(state: TrackState, frame: _Frame, name: str, params: TrackerParams, reason: str,
          detail: str, u_pr: float, v_pr: float, range_m: float, score: float, in_image: bool,
          tpl=None, tpl_range=_NAN, count: bool = True) -> tuple[TrackState, TrackResult]:
    n_fail = state.n_fail + int(count)
    if n_fail >= params.N_d:
        mem, mem_r = state.memory, state.memory_range_m
        if state.template_src is not None and np.isfinite(state.template_src_range_m):
            mem, mem_r = state.template_src, state.template_src_range_m
        new = _deleted(state, params, mem, mem_r)
        detail = f"{detail};TRACK_DELETED({n_fail})"
    else:
        new = replace(state, n_fail=n_fail)
        if tpl is not None:
            new = replace(new, template=tpl, template_range_m=tpl_range)
    status = "lost" if in_image else "not_in_fov"
    return new, _none(frame, name, status, reason, detail, u_pr, v_pr, range_m, score)


# ------------------------------------------------------------------------------ public API
def track_target(state: TrackState, t: float, image, camera: PinholeCamera, C_bc, C_nb,
                 name: str, target: TargetInput, params: TrackerParams,
                 valid_mask: np.ndarray | None = None) -> tuple[TrackState, TrackResult]:
    """One step of the state machine for one target (pure: returns the new state).

    This is the paper's single-target algorithm; :meth:`Tracker.step` adds the several-target
    logic (claimed pixels, joint detection) on top of it.

    Parameters
    ----------
    state : TrackState
        The target's state after the previous frame (``TrackState()`` to start).
    t : float
        Frame time, s.
    image : ndarray
        Grey (H, W) or BGR(A) frame, uint8/uint16/float; anything else is "unreadable".
    camera : PinholeCamera
    C_bc : array_like, shape (3, 3)
        Camera → body rotation (mount).
    C_nb : array_like, shape (3, 3)
        Coarse tracker attitude, body → NED.
    name : str
        Target name (copied into the result).
    target : TargetInput
    params : TrackerParams
    valid_mask : ndarray of bool, shape (H, W), optional
        Static mask, ``False`` where pixels must be ignored.

    Returns
    -------
    (TrackState, TrackResult)
    """
    frame = _make_frame(t, image, camera, C_bc, C_nb, valid_mask)
    return _step(state, frame, name, target, params)


def _make_frame(t, image, camera, C_bc, C_nb, valid_mask) -> _Frame:
    img, bad = _grey(image, camera)
    try:
        Cnb = np.asarray(C_nb, dtype=float).reshape(3, 3)
    except (TypeError, ValueError):
        Cnb = np.full((3, 3), np.nan)
    try:
        Cbc = np.asarray(C_bc, dtype=float).reshape(3, 3)
    except (TypeError, ValueError):
        Cbc = np.full((3, 3), np.nan)
    if valid_mask is not None and img is not None and valid_mask.shape != img.shape:
        raise ValueError(f"valid_mask: shape {valid_mask.shape} differs from the frame "
                         f"{img.shape}")
    try:
        tf = float(t)
    except (TypeError, ValueError):
        tf = _NAN
    return _Frame(tf, img, bad, camera, Cbc, Cnb, valid_mask)


def _step(state: TrackState, frame: _Frame, name: str, target: TargetInput,
          params: TrackerParams, exclude=()) -> tuple[TrackState, TrackResult]:
    bad = _frame_problem(state, frame, name, params)
    if bad is not None:
        return bad
    if state.mode == "track":
        return _track(state, frame, name, target, params, exclude)
    return _detect(state, frame, name, target, params, exclude)


def _frame_problem(state: TrackState, frame: _Frame, name: str, params: TrackerParams):
    """(state, result) when the frame or the attitude is unusable, else None."""
    if frame.image is None:
        if state.mode == "track":
            return _fail(state, frame, name, params, frame.bad_reason, f"FRAME:{frame.bad_reason}",
                         _NAN, _NAN, state.range_m, _NAN, True)
        return state, _none(frame, name, "lost", frame.bad_reason, f"FRAME:{frame.bad_reason}")
    if not (np.all(np.isfinite(frame.C_nb)) and np.all(np.isfinite(frame.C_bc))):
        if state.mode == "track":
            return _fail(state, frame, name, params, "nan_hint", "PRED:nan_hint(attitude)",
                         _NAN, _NAN, state.range_m, _NAN, True)
        return state, _none(frame, name, "lost", "nan_hint", "DET:nan_hint(attitude)")
    return None


def _claim(res: TrackResult, params: TrackerParams, camera: PinholeCamera):
    """Exclusion zone of a measurement: the target's expected extent around it."""
    r = res.range_m if np.isfinite(res.range_m) else 100.0
    w, h = _expected_size(r, params, camera)
    return (res.u, res.v, max(w, h, 3.0))


class Tracker:
    """Runs :func:`track_target` for several targets frame after frame (one track each).

    Parameters
    ----------
    params : TrackerParams, optional
    valid_mask : ndarray of bool, shape (H, W), optional
        Static mask (``False`` = ignore: burned-in text, own airframe).

    Examples
    --------
    >>> trk = Tracker(TrackerParams())                                  # doctest: +SKIP
    >>> out = trk.step(t, img, cam, C_bc, C_nb, {"deputy1": TargetInput(select, rho_n)})
    """

    def __init__(self, params: TrackerParams | None = None,
                 valid_mask: np.ndarray | None = None) -> None:
        self.params = params if params is not None else TrackerParams()
        if valid_mask is not None:
            vm = np.asarray(valid_mask)
            if vm.ndim != 2:
                raise ValueError(f"valid_mask: expected a 2-D boolean image, got {vm.shape}")
            vm = vm.astype(bool)
            vm.setflags(write=False)
            valid_mask = vm
        self.valid_mask = valid_mask
        self._states: dict[str, TrackState] = {}
        # Several targets: no det_widen_deleted. Their joint detection in the taller stripe
        # finds the other deputies' candidates as well and is then ambiguous more often
        # (ft1-2dep 8931: det_ambiguous 105 → 132 frames, CD 74.3 → 69.4 %).
        self._params_multi = (self.params.replace(det_widen_deleted=False)
                              if self.params.det_widen_deleted else self.params)
        # Last common image offset measured − eq. (1)-(2) prediction (several targets).
        self._offset: np.ndarray | None = None
        self._offset_t = _NAN

    @property
    def states(self) -> Mapping[str, TrackState]:
        """Current state per target (read-only view)."""
        return dict(self._states)

    @property
    def n_upd(self) -> dict[str, int]:
        """Template updates so far, per target (the paper's N_upd)."""
        return {k: s.n_upd for k, s in self._states.items()}

    def reset(self, target: str | None = None) -> None:
        """Forget one target's track (or all)."""
        if target is None:
            self._states.clear()
        else:
            self._states.pop(target, None)

    def step(self, t: float, image, camera: PinholeCamera, C_bc, C_nb,
             targets: Mapping[str, TargetInput]) -> dict[str, TrackResult]:
        """Process one frame for every target in ``targets``.

        Parameters
        ----------
        t : float
            Frame time, s.
        image : ndarray
            The frame (see :func:`track_target`).
        camera : PinholeCamera
        C_bc : array_like, shape (3, 3)
            Camera → body.
        C_nb : array_like, shape (3, 3)
            Coarse attitude, body → NED, at the frame time.
        targets : mapping name → TargetInput
            Targets absent from the mapping keep their state and get no result.

        Returns
        -------
        dict name → TrackResult
        """
        frame = _make_frame(t, image, camera, C_bc, C_nb, self.valid_mask)
        p = self.params if len(targets) <= 1 else self._params_multi
        out: dict[str, TrackResult] = {}
        claimed: list[tuple[float, float, float]] = []
        anchors: list[np.ndarray] = []
        states = {n: self._states.get(n, TrackState()) for n in targets}
        # A track deleted in this frame is detected again from the next one (Figure 3).
        det = [n for n in targets if states[n].mode != "track"]
        # Eq. (1)-(2) predictions of every target: each measurement must fit its own target's
        # hint better than any other's (_hint_conflict).
        hints = self._hints(frame, targets) if len(targets) > 1 else {}
        offsets: dict[str, np.ndarray] = {}
        # 1) Existing tracks first; a pixel claimed by one target is not searched by another.
        for name, target in targets.items():
            if name in det:
                continue
            before = states[name]
            states[name], res = _step(before, frame, name, target, p, tuple(claimed))
            if res.declared:
                other = self._hint_conflict(name, res, hints, offsets, frame.t)
                if other:
                    states[name], failed = _fail(
                        before, frame, name, p, "assoc_other_target",
                        f"{res.detail};{_assoc_note(other)}@({res.u:.1f}/{res.v:.1f})", res.u_pr, res.v_pr,
                        res.range_m, res.score, True)
                    res = _refused(failed, res)
            out[name] = res
            if res.declared:
                if len(targets) > 1:  # a claim only keeps the other targets off this pixel
                    claimed.append(_claim(res, p, camera))
                if name in hints:
                    offsets[name] = np.array([res.u, res.v]) - hints[name]
                if det:  # anchors only serve detections in this frame
                    anchor = self._anchor(res, frame, target)
                    if anchor is not None:
                        anchors.append(anchor)
        # 2) Detections: one target alone is the paper's stripe search; several (or one with
        #    tracked neighbours) are associated through their common prediction offset.
        jobs: dict[str, _DetJob] = {}
        for name in det:
            bad = _frame_problem(states[name], frame, name, p)
            job = bad if bad is not None else _detect_prepare(states[name], frame, name,
                                                               targets[name], p)
            if isinstance(job, _DetJob):
                jobs[name] = job
            else:
                states[name], out[name] = job
        if len(jobs) == 1 and not anchors:
            (name, job), = jobs.items()
            m, job, note = _det_match(frame, job, p, tuple(claimed))
            states[name], out[name] = _detect_finish(states[name], frame, name, job, m, p, note)
        elif jobs:
            best, cands = {}, {}
            for name, job in jobs.items():
                hat, raw_min = _tm_filter(job.tpl, _expected_size(job.range_m, p, camera), p)
                best[name], cands[name] = match_candidates(
                    frame.image, job.tpl, job.bounds, frame.valid_mask, p.det_candidates,
                    p.tau_det, None, p.subpixel, p.tm_cov_scale, p.tm_cov_floor_px,
                    tuple(claimed), hat, raw_min)
            assign = _associate(jobs, cands, anchors, p.assoc_tol_px)
            for name, job in jobs.items():
                if name in assign:
                    states[name], out[name] = _detect_finish(states[name], frame, name, job,
                                                             assign[name], p, ":assoc")
                elif cands[name]:
                    states[name], out[name] = states[name], _none(
                        frame, name, job.out_status, "det_ambiguous",
                        f"DET:det_ambiguous({len(cands[name])} peaks, none consistent)",
                        job.u_pr, job.v_pr, job.range_m, best[name].score)
                else:
                    states[name], out[name] = _detect_finish(states[name], frame, name, job,
                                                             best[name], p)
        # Detections (single or joint) face the same identity check as the tracks, against
        # the offset of the targets measured before them (this frame, else the memory).
        for name in jobs:
            res = out[name]
            if not res.declared:
                continue
            # A joint detection that found every target in view settled the identities
            # itself (_associate: all peaks fit one common offset); a lone peak has nothing
            # to tell two hints apart but a known offset.
            lone = ":assoc" not in res.detail or not all(
                out[n].declared for n in hints if n in out)
            other = self._hint_conflict(name, res, hints, offsets, frame.t, detection=lone)
            if other:
                states[name] = self._states.get(name, TrackState())
                out[name] = _refused(_none(frame, name, "lost", "assoc_other_target",
                                           f"{res.detail};{_assoc_note(other)}@({res.u:.1f}/{res.v:.1f})",
                                           res.u_pr, res.v_pr, res.range_m, res.score), res)
            elif name in hints:
                offsets[name] = np.array([res.u, res.v]) - hints[name]
        if offsets:
            self._offset = np.median(np.array(list(offsets.values())), axis=0)
            self._offset_t = frame.t
        self._states.update(states)
        return {name: out[name] for name in targets}

    def _hints(self, frame: _Frame, targets: Mapping[str, TargetInput]) -> dict[str, np.ndarray]:
        """Eq. (1)-(2) pixel ``(u_pr, v_pr)`` of every target whose hint is usable."""
        out: dict[str, np.ndarray] = {}
        if frame.image is None or not np.all(np.isfinite(frame.C_nb)):
            return out
        H = frame.image.shape[0]
        for name, target in targets.items():
            rho = _finite_rho(target.rho_n)
            if rho is None:
                continue
            try:
                h = predict_detection(rho, frame.C_nb, frame.C_bc, frame.camera)
            except ValueError:
                continue
            v = float(h.v_pr)
            # A target whose hinted row is far off the image cannot be confused with one in it.
            if h.in_front and np.isfinite(h.u_pr) and -self.params.W_v_det <= v <= H + \
                    self.params.W_v_det:
                out[name] = np.array([float(h.u_pr), v])
        return out

    def _hint_conflict(self, name: str, res: TrackResult, hints: dict[str, np.ndarray],
                       offsets: dict[str, np.ndarray], t: float,
                       detection: bool = False) -> str:
        """Name of another target this measurement fits better than its own, else ''.

        The name ends in ``!`` when no offset is known and the measurement is a lone
        detection (it may be either target).

        Several targets (beyond the paper): the eq. (1)-(2) predictions ``h`` are wrong by
        hundreds of pixels, but by nearly the same offset ``o`` for every target (the
        tracker's attitude error), so target *j* is expected near ``h_j + o``. A measurement
        of target *i* closer to ``h_j + o`` than to ``h_i + o`` belongs to *j* (the two
        tracks would otherwise swap identities, or one target feed two tracks). ``o`` is the
        median offset ``measured − h`` of the targets already measured in this frame, else
        of the last frame with a measurement if not older than ``assoc_memory_s``. Without
        any offset a track is trusted (its window follows its own past), but a detection is
        not when another target is in view: its single peak fits either hint equally.
        """
        if not self.params.assoc_hint_check or name not in hints or len(hints) < 2:
            return ""
        others = [n for n in hints if n != name]
        if offsets:
            off = np.median(np.array(list(offsets.values())), axis=0)
        elif (self._offset is not None and np.isfinite(self._offset_t)
              and 0.0 <= t - self._offset_t <= self.params.assoc_memory_s):
            off = self._offset
        else:
            return f"{others[0]}!" if detection else ""
        uv = np.array([res.u, res.v])
        d_own = float(np.hypot(*(uv - hints[name] - off)))
        d, who = min((float(np.hypot(*(uv - hints[n] - off))), n) for n in others)
        return who if d < d_own else ""


    def start(self, t: float, image, camera: PinholeCamera, C_bc, C_nb, name: str,
              target: TargetInput, uv, search_px: float = 3.0) -> TrackResult:
        """Start a track at a known position instead of detecting it.

        The start that classical single-object trackers get (a hand-drawn or ground-truth
        box): the detector's template (``target.select_template`` at the hinted range) is
        matched within ``±search_px`` of ``uv`` instead of over the stripe, and the usual
        detection check (γmax > τ_det; not ``det_attach_gamma``, which refuses stripe peaks
        on clutter) and template cut follow. Any previous track of
        ``name`` is replaced. Failures return a result with a reason, as :meth:`step` does.

        Parameters
        ----------
        t, image, camera, C_bc, C_nb
            As for :meth:`step`.
        name : str
        target : TargetInput
        uv : (float, float)
            Known target centre, px.
        search_px : float
            Half-size of the search around ``uv``, px.

        Returns
        -------
        TrackResult
            ``method='DET'`` with ``detail`` ending in ``:start`` when the track started.
        """
        frame = _make_frame(t, image, camera, C_bc, C_nb, self.valid_mask)
        state = TrackState(n_upd=self._states.get(name, TrackState()).n_upd)
        bad = _frame_problem(state, frame, name, self.params)
        if bad is not None:
            self._states[name], res = bad
            return res
        job = _detect_prepare(state, frame, name, target, self.params)
        if not isinstance(job, _DetJob):
            self._states[name], res = job
            return res
        u, v = float(uv[0]), float(uv[1])
        job = replace(job, bounds=(u - search_px, u + search_px, v - search_px, v + search_px))
        m, job, note = _det_match(frame, job, self.params)
        self._states[name], res = _detect_finish(state, frame, name, job, m, self.params,
                                                 note + ":start", known_position=True)
        return res

    def _anchor(self, res: TrackResult, frame: _Frame, target: TargetInput):
        """Offset measurement − eq. (1)–(2) prediction of a tracked target, or None."""
        rho = _finite_rho(target.rho_n)
        if rho is None:
            return None
        try:
            hint = predict_detection(rho, frame.C_nb, frame.C_bc, frame.camera)
        except ValueError:
            return None
        if not hint.in_front:
            return None
        return np.array([res.u - float(hint.u_pr), res.v - float(hint.v_pr)])
