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
``empty_stripe``           the detection stripe misses the image (status not_in_fov)
``no_template_for_range``  the database has no template for the hinted range, or it is unusable
``template_too_large``     the template does not fit the image
``window_outside_image``   the tracking window misses the image (TM-inside and MF skipped)
``target_at_border``       best match or blob touches the image edge (the target may be cut)
``masked``                 every candidate position overlaps the static mask
``below_threshold``        γmax not above the threshold
``mf_none``, ``mf_ambiguous``  no / several morphological candidates
``det_ambiguous``          several targets detected together: this one's stripe peaks fit none
                           of the positions implied by the others, or equally well a second
                           assignment (one visible target, two hints) — see below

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

Rotations (DESIGN §3): ``C_nb`` body → NED (the autopilot's coarse attitude), ``C_bc`` camera →
body. The paper's ``R_nb`` is our ``C_bn``; the predictions are in :mod:`vision.hints`.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, replace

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
from vision.matching import MatchResult, match_candidates, match_template
from vision.morphology import morphological_detect
from vision.params import TrackerParams
from vision.template import MIN_TEMPLATE_PX, adapt_template_scale, should_update, update_template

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

TemplateSelector = Callable[[float], "tuple[np.ndarray, float] | None"]


def _ro(a: np.ndarray, dtype=float) -> np.ndarray:
    a = np.array(a, dtype=dtype)
    a.setflags(write=False)
    return a


_NAN3 = _ro(np.full(3, np.nan))
_NAN22 = _ro(np.full((2, 2), np.nan))
_NAN33 = _ro(np.full((3, 3), np.nan))


@dataclass(frozen=True)
class TargetInput:
    """What the tracker knows about one target in one frame.

    Attributes
    ----------
    select_template : callable
        ``select_template(range_m) -> (template, template_range_m)`` or None: the database
        template for a range (grey 2-D array centred on the target) and the range it was taken
        at. Raising ``LookupError``/``ValueError`` or returning None means "no template".
    rho_n : array_like, shape (3,), optional
        Relative position tracker → target in NED, m (broadcast / DGPS); None if unknown.
        Detection needs it; while tracking it only supplies the range (and, with
        ``tr_relative_motion``, the relative motion), so a missing one is tolerated there.
    range_m : float, optional
        Range hint, m, overriding ``|rho_n|`` (e.g. from the target's expected image size).
    """

    select_template: TemplateSelector
    rho_n: np.ndarray | None = None
    range_m: float | None = None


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
        Sub-pixel (distorted) pixel of the target centre, px; NaN without a measurement.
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


def _select(target: TargetInput, range_m: float):
    """Database template for the range, or None (never raises)."""
    try:
        out = target.select_template(range_m)
    except (LookupError, ValueError):
        return None
    if out is None:
        return None
    try:
        tpl, tpl_range = out
        tpl_range = float(tpl_range)
    except (TypeError, ValueError):
        return None
    tpl = _valid_template(tpl)
    if tpl is None or not (np.isfinite(tpl_range) and tpl_range > 0):
        return None
    return tpl, tpl_range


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


def _match(frame: _Frame, tpl: np.ndarray, bounds, params: TrackerParams,
           exclude=()) -> MatchResult:
    return match_template(frame.image, tpl, bounds, frame.valid_mask, params.subpixel,
                          params.tm_cov_scale, params.tm_cov_floor_px, exclude)


def _cut_template(frame: _Frame, uv, size_wh, expected_wh, params: TrackerParams):
    return update_template(frame.image, (float(uv[0]), float(uv[1])), size_wh, expected_wh,
                           params.recenter, params.recenter_max_px, frame.valid_mask,
                           deadband_px=params.recenter_deadband_px)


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
    try:
        rows = stripe_rows(v_pr, params.W_v_det, H)
    except ValueError:
        rows = None
    if rows is None or rows.empty:
        return state, _none(frame, name, "not_in_fov", "empty_stripe", "DET:empty_stripe",
                            u_pr, v_pr, range_m)
    # The hinted u is unreliable (heading error, Table 3: hundreds of px), so a failed
    # detection says "not in the field of view" only when the hinted row is off the image.
    out_status = "lost" if -0.5 <= v_pr <= H - 0.5 else "not_in_fov"
    sel = _select(target, range_m)
    if sel is None:
        return state, _none(frame, name, out_status, "no_template_for_range",
                            f"DET:no_template_for_range({range_m:.1f} m)", u_pr, v_pr, range_m)
    db_tpl, db_range = sel
    tpl, tpl_range = _scaled(db_tpl, db_range, range_m, params)
    bounds = (0.0, W - 1.0, float(rows.v0), float(rows.v1 - 1))
    return _DetJob(rho, range_m, u_pr, v_pr, tpl, tpl_range, bounds, out_status)


def _detect_finish(state: TrackState, frame: _Frame, name: str, job: _DetJob, m: MatchResult,
                   params: TrackerParams, note: str = "") -> tuple[TrackState, TrackResult]:
    """Accept or reject the chosen detection peak (decision point "Detection check")."""
    args = (job.u_pr, job.v_pr, job.range_m)
    if not m.ok:
        reason = _match_reason(m)
        return state, _none(frame, name, job.out_status, reason, f"DET:{reason}{note}", *args)
    if not m.score > params.tau_det:
        return state, _none(frame, name, job.out_status, "below_threshold",
                            f"DET:below_threshold({m.score:.3f}){note}", *args, m.score)
    if m.at_image_border:
        return state, _none(frame, name, job.out_status, "target_at_border",
                            f"DET:target_at_border({m.score:.3f}){note}", *args, m.score)
    # Detected: the tracking template is cut from this image (paper Section 4.2, first line).
    tpl = job.tpl
    exp_wh = _expected_size(job.range_m, params, frame.camera)
    upd = _cut_template(frame, m.uv, (tpl.shape[1], tpl.shape[0]), exp_wh, params)
    src, src_range = (upd.template, job.range_m) if upd.ok else (tpl, job.tpl_range_m)
    detail = f"DET:ok({m.score:.3f}){note}" + ("" if upd.ok else f";UPD:{upd.reason}")
    res = _measurement(frame, name, "detected", "DET", m.uv, m.cov_uv, m.score, detail,
                       *args, upd.ok)
    new = TrackState(mode="track", template=src, template_range_m=src_range, template_src=src,
                     template_src_range_m=src_range, los_c=res.los_c, C_nb=_ro(frame.C_nb),
                     t=frame.t, rho_n=_ro(job.rho), range_m=job.range_m, n_fail=0,
                     n_upd=state.n_upd + int(upd.ok))
    return new, res


def _detect(state: TrackState, frame: _Frame, name: str, target: TargetInput,
            params: TrackerParams, exclude=()) -> tuple[TrackState, TrackResult]:
    job = _detect_prepare(state, frame, name, target, params)
    if not isinstance(job, _DetJob):
        return job
    m = _match(frame, job.tpl, job.bounds, params, exclude)
    return _detect_finish(state, frame, name, job, m, params)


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
    try:
        kw = {}
        dt = frame.t - state.t
        if (params.tr_relative_motion and rho is not None and state.rho_n is not None
                and np.isfinite(dt) and dt > 0):
            kw = dict(rho_n_rate=(rho - state.rho_n) / dt, dt=dt,
                      range_m=float(np.linalg.norm(state.rho_n)))
        hint = predict_tracking(state.los_c, state.C_nb, frame.C_nb, frame.C_bc, cam, **kw)
    except ValueError as exc:
        structural = "nan_hint"
        steps.append(f"PRED:nan_hint({exc})")
    if hint is not None:
        u_pr, v_pr, in_image = float(hint.u_pr), float(hint.v_pr), bool(hint.in_image)

    # Working template at the current range (rescaled from the source, never cumulatively).
    tpl, tpl_range = state.template, state.template_range_m
    if (params.scale_adapt and np.isfinite(range_m)
            and abs(tpl_range / range_m - 1.0) > params.scale_tol):
        tpl, tpl_range = _scaled(state.template_src, state.template_src_range_m, range_m, params)
    exp_wh = _expected_size(range_m, params, cam)

    bounds = None
    if hint is not None and hint.in_front:
        try:
            box = window_box(u_pr, v_pr, params.W_u_tr, params.W_v_tr, W, H)
        except ValueError:  # a non-finite projection (extreme distortion): no window
            box = None
        if box is not None and not box.empty:
            bounds = (float(box.u0), float(box.u1 - 1), float(box.v0), float(box.v1 - 1))
    if hint is not None and bounds is None:
        structural = structural or "window_outside_image"
        steps.append("TM_IN:window_outside_image;MF:window_outside_image")

    result = None
    gamma_in = _NAN
    if bounds is not None:
        # ---- TM inside the window
        m = _match(frame, tpl, bounds, params, exclude)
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
        else:
            steps.append(f"TM_IN:ok({m.score:.3f})")
            updated = False
            new_src, new_src_range = state.template_src, state.template_src_range_m
            if should_update(m.score, params.tau_tr_in, params.tau_upd):
                upd = _cut_template(frame, m.uv, (tpl.shape[1], tpl.shape[0]), exp_wh, params)
                steps.append("UPD:ok" if upd.ok else f"UPD:{upd.reason}")
                if upd.ok:
                    updated = True
                    new_src, new_src_range = upd.template, range_m
                    tpl, tpl_range = upd.template, range_m
            result = ("TM_IN", m.uv, m.cov_uv, m.score, _NAN, updated, new_src, new_src_range)
        # ---- morphological filtering in the same window
        if result is None:
            b = morphological_detect(
                frame.image, bounds, exp_wh, n_bh=params.n_BH, polarity=params.polarity,
                template=tpl, stats=params.bh_stats, se_scale=params.se_scale,
                merge_px=params.mf_merge_px, min_blob_px=params.mf_min_blob_px,
                min_blob_frac=params.mf_min_blob_frac, max_blob_frac=params.mf_max_blob_frac,
                sigma_floor=params.bh_sigma_floor, valid_mask=frame.valid_mask,
                cov_scale=params.mf_cov_scale, cov_floor_px=params.mf_cov_floor_px,
                exclude=exclude)
            if b.ok:
                steps.append(f"MF:ok({b.polarity},{b.snr:.1f})")
                result = ("MF", b.uv, b.cov_uv, gamma_in, b.snr, False, state.template_src,
                          state.template_src_range_m)
            else:
                r = b.reason or "mf_none"
                steps.append(f"MF:{r}({b.n_candidates})" if r == "mf_ambiguous" else f"MF:{r}")
                if r in _STRUCTURAL or r == "region_outside_image":
                    r = "window_outside_image" if r == "region_outside_image" else r
                    structural = structural or r
                mf_reason = r
    # ---- TM over the whole image
    if result is None:
        m = _match(frame, tpl, None, params, exclude)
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
            else:
                steps.append(f"TM_OUT:ok({m.score:.3f})")
                result = ("TM_OUT", m.uv, m.cov_uv, m.score, _NAN, False, state.template_src,
                          state.template_src_range_m)

    detail = ";".join(steps)
    if result is not None:
        method, uv, cov, score, snr, updated, src, src_range = result
        res = _measurement(frame, name, "tracked", method, uv, cov, score, detail, u_pr, v_pr,
                           range_m, updated, snr)
        new = replace(state, template=tpl, template_range_m=tpl_range, template_src=src,
                      template_src_range_m=src_range, los_c=res.los_c, C_nb=_ro(frame.C_nb),
                      t=frame.t, rho_n=_ro(rho) if rho is not None else state.rho_n,
                      range_m=range_m, n_fail=0, n_upd=state.n_upd + int(updated))
        return new, res
    reason = structural or mf_reason or last_reason or "below_threshold"
    return _fail(state, frame, name, params, reason,
                 detail, u_pr, v_pr, range_m, last_score, in_image, tpl, tpl_range)


def _fail(state: TrackState, frame: _Frame, name: str, params: TrackerParams, reason: str,
          detail: str, u_pr: float, v_pr: float, range_m: float, score: float, in_image: bool,
          tpl=None, tpl_range=_NAN) -> tuple[TrackState, TrackResult]:
    n_fail = state.n_fail + 1
    if n_fail >= params.N_d:
        new = TrackState(n_upd=state.n_upd)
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
        p = self.params
        out: dict[str, TrackResult] = {}
        claimed: list[tuple[float, float, float]] = []
        anchors: list[np.ndarray] = []
        states = {n: self._states.get(n, TrackState()) for n in targets}
        # A track deleted in this frame is detected again from the next one (Figure 3).
        det = [n for n in targets if states[n].mode != "track"]
        # 1) Existing tracks first; a pixel claimed by one target is not searched by another.
        for name, target in targets.items():
            if name in det:
                continue
            states[name], res = _step(states[name], frame, name, target, p, tuple(claimed))
            out[name] = res
            if res.declared:
                claimed.append(_claim(res, p, camera))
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
            m = _match(frame, job.tpl, job.bounds, p, tuple(claimed))
            states[name], out[name] = _detect_finish(states[name], frame, name, job, m, p)
        elif jobs:
            best, cands = {}, {}
            for name, job in jobs.items():
                best[name], cands[name] = match_candidates(
                    frame.image, job.tpl, job.bounds, frame.valid_mask, p.det_candidates,
                    p.tau_det, None, p.subpixel, p.tm_cov_scale, p.tm_cov_floor_px,
                    tuple(claimed))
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
        self._states.update(states)
        return {name: out[name] for name in targets}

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
