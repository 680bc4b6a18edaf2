"""All parameters of the vision front-end in one frozen dataclass, with the paper's defaults.

The paper's operational settings (Section 5.4, Table 5) are the defaults: the three correlation
thresholds at 0.86, τ_upd 0.87, a 100 px detection stripe, a 50×50 px tracking window and
τ_pix = 10 px for the metrics. Parameters the paper leaves open are chosen and justified in the
field docs below. The CLI overrides any of them with ``--set key=value``, parsed by
:meth:`TrackerParams.replace_from_strings`.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any

from vision.matching import SUBPIXEL_METHODS, TM_COV_SCALE
from vision.morphology import ATTACH_MIN_REACH_PX, HAT_SHAPES, MF_COV_SCALE, POLARITIES

__all__ = ["RECENTER_METHODS", "BH_STATS", "TM_PREFILTERS", "TrackerParams"]

RECENTER_METHODS = ("harris", "centroid", "anchor", "none")
BH_STATS = ("robust", "plain")
TM_PREFILTERS = ("hat", "none")

_CHOICES: dict[str, tuple[str, ...]] = {
    "polarity": tuple(p for p in POLARITIES),
    "subpixel": SUBPIXEL_METHODS,
    "recenter": RECENTER_METHODS,
    "bh_stats": BH_STATS,
    "tm_prefilter": TM_PREFILTERS,
    "hat_shape": HAT_SHAPES,
    "tr_hat_shape": ("same",) + tuple(HAT_SHAPES),
}
_TRUE = {"1", "true", "yes", "on"}
_FALSE = {"0", "false", "no", "off"}


@dataclass(frozen=True)
class TrackerParams:
    """Parameters of detection, tracking, template update and metrics.

    Thresholds and windows (paper Sections 4 and 5.4)
    ------------------------------------------------
    tau_det : float
        Detection threshold on γmax (NCC in the stripe), paper 0.86.
    tau_tr_in : float
        TM-inside acceptance threshold, paper 0.86.
    tau_tr_out : float
        TM-outside (whole image) acceptance threshold, paper 0.86.
    tau_upd : float
        Template update when ``tau_tr_in < γmax < tau_upd`` (eq. 7), paper 0.87. With
        ``tau_upd <= tau_tr_in`` the template is renewed only at detections.
    W_v_det : int
        Height of the detection stripe around ``v_pr``, px, paper 100. It bounds the target
        *centre*; the matcher reads half a template more on each side.
    W_u_tr, W_v_tr : int
        Tracking window (TM-inside and MF) around the eq. (4) prediction, px, paper 50×50
        (the target centre within ±25 px of the prediction, as in the paper's Section 5.4).
    N_d : int
        Track deletion after this many consecutive tracking failures, frames. The paper only
        says it "depends on the frame rate"; 3 frames at its 1 Hz: after ~3 s of coasting the
        eq. (4) prediction (which ignores relative motion, ~40 px/frame in its flights) has left
        the 50 px window anyway, and a 360° turn hides the target for ~4 frames (22 frames out
        of view over 6 turns in FT 1), after which a fresh detection with the database template
        is safer than whole-image matching with a stale template. :meth:`for_rate` rescales it.

    Morphological filtering (Section 4.2.2)
    ---------------------------------------
    n_BH : float
        Binarisation factor of eq. (6), paper range 6–8. 6: the lower end, because with
        ``bh_stats='robust'`` σ is the noise of the filtered background alone, so 6σ already
        rejects noise peaks (a Gaussian tail of ~1e-9 per pixel) while keeping the far, faint
        target (at 153 m it covers a few px and its contrast drops with the atmosphere).
    bh_stats : {'robust', 'plain'}
        μ_BH, σ_BH of eq. (6) as median / 1.4826·MAD (default) or mean / std (literal eq. 6;
        the target inflates σ, see :mod:`vision.morphology`).
    polarity : {'auto', 'dark', 'bright', 'both'}
        Bottom-hat (dark target), top-hat (bright) or chosen automatically from the template.
    se_scale : float
        Structuring element = ``se_scale`` × the expected target size (odd, ≥ 3 px).
    mf_merge_px : float
        Fragments closer than this (distance transform) form one candidate, px.
    mf_min_blob_px : int
        Minimum candidate size, px (also ``mf_min_blob_frac`` × the expected area).
    mf_min_blob_frac, mf_max_blob_frac : float
        Candidate size limits relative to the expected target area ``w·h``.
    mf_grey_pick : float
        With several MF candidates (``mf_ambiguous``) and the previous frame measured, the
        only candidate whose grey-level NCC with the track's template is at least this is
        taken (``MF_PICK:grey`` in the detail; beyond the paper; 0 = off, the default). The
        rivals of a target above a ridge are bumps of the skyline, unlike the template in
        grey levels. Measured on 44 fresh flights at 0.5 (docs/vision.md §8.0.11): CD +0.1 to
        +3.9 points (means per preset), but FA+WD up on eight flights and beyond the
        acceptance on three (ft1 7823 0 → 2.01 %): off.
    mf_dominant : float
        With several MF candidates (``mf_ambiguous``) and the previous frame measured, the
        strongest candidate is taken when its peak (in σ) is at least this many times every
        other candidate's and it lies within ``mf_gate_px`` of the prediction
        (``MF_PICK:dominant`` in the detail; beyond the paper; 0 = off). A target in front of
        a bright or saturated sky stands out far above the skyline bumps and cloud wisps that
        share its window. Measured in docs/vision.md §8.0.14.
    mf_chain_gamma, mf_chain_n
        An MF fix after ``mf_chain_n`` MF fixes in a row (no template match since,
        ``TrackState.n_mf``; 1 frame, the camera's 1 s at the paper's rate: :meth:`for_rate`)
        is refused (``mf_unconfirmed``, ``MF_CHAIN:unconfirmed`` in the detail; TM-outside
        follows) when TM-inside's best γ in the window is below this (beyond the paper; 0 =
        off): the MF takes any single compact blob, and a track that lives on such fixes
        while its template fits nowhere in the window has lost the target's appearance — the
        long wrong runs on fresh flights were such chains, a bump of the skyline or a terrain
        blob at the prediction (docs/vision.md §8.0.14).
    mf_split_frac : float
        A merged candidate larger than ``mf_max_blob_frac`` whose peak passes ``mf_min_snr``
        is cut again at ``μ_BH + mf_split_frac·(peak − μ_BH)`` inside its own pixels, and the
        parts are judged by the same rules (beyond the paper; 0: such a blob is dropped, the
        paper's size rule). A target next to a cloud edge or a sun-glare band on a flat sky
        merges with the edge's fringe at the eq. (6) threshold into one blob 1–2.5× too
        large; dropping it left a cloud smudge or a ridge bump elsewhere in the window as
        the "only" candidate, a wrong fix with the target in plain view (ft1 7825 frame 163,
        7836 frame 250). Measured on 28 fresh flights (docs/vision.md §8.0.9): CD +0.2 /
        +0.2 / +1.1 points (ft1 / ft2 / ft3 means), FA+WD −0.04 / 0 / −0.22, ft1 with
        FA+WD = 0 on 10 of 14 instead of 9; 0.3 gives the same, 0.7 less; the real
        sequences are unchanged.
    bh_sigma_floor : float
        Lower bound on σ_BH, grey levels.
    mf_min_snr : float
        A candidate's peak response must be at least this many σ_BH above μ_BH (beyond the
        paper; :mod:`vision.morphology`); 0 disables it.

    Template matching input (beyond the paper)
    ------------------------------------------
    tm_prefilter : {'hat', 'none'}
        What the NCC of eqs. (3) and (5) correlates. ``'none'``: grey levels, the paper's
        literal reading. ``'hat'`` (default): the local-contrast images of frame and template
        — bottom-hat for a dark target, top-hat for a bright one, grey levels when the
        polarity is unclear (``polarity``, from the template when ``'auto'``), with the morphological
        filter's range-scaled element (``se_scale``). A target of a few pixels is matched
        with a template that is mostly background; a horizon, a cloud edge or a terrain
        level behind the target then changes γ more than the target does (measured on the
        simulated flights: the database template scores a median 0.58 at the true position
        in grey levels, 0.86 in local contrast; frame-to-frame templates 0.94 vs 0.96).
        The thresholds keep their meaning (a normalised correlation in [−1, 1]).
    tm_raw_min : float
        With ``'hat'``, in the wide searches (detection stripe, TM-outside): a position is a
        candidate only if its grey-level NCC is at least this (a rejected position keeps
        the lower of its two scores). Contrast blobs of the target's size and shape whose
        grey-level pattern does not resemble the template (dark skyline or terrain clutter:
        grey-level NCC near zero or negative) are rejected. Not applied inside the tracking
        window, where a template cut from the image carries a background that may have
        changed. 0.5: on the simulated flights no false stripe peak above 0.86 passed it,
        at the cost of ~1/6 of the true detections (0.3 let 0.5 % of the frames through
        with a false peak). −1 disables the gate.
    hat_shape : {'rect', 'lines'}
        Structuring element of the hat filters (the ``'hat'`` matching input and the
        morphological filter). ``'rect'`` (default): one rectangle of ``se_scale`` × the
        expected size, the paper's. ``'lines'``: the background is the union of openings
        (closings for a dark target) by a horizontal and a vertical line of those lengths
        (:func:`vision.morphology.line_hat_filter`), which also removes thin elongated
        clutter — a pole, a tower strut, a tree line's rim — that the rectangle keeps at full
        contrast next to or under the target. Set by ``coopnav track-sequence`` (ground-to-air
        footage, where the target crosses such structures); the simulated flights keep the
        rectangle outside the tracking window (``tr_hat_shape``).
    tr_hat_shape : {'lines', 'rect', 'same'}
        Structuring element of the hat filter of the tracking-window template matches only
        (TM-inside, and the checks of its eq. (7) updates: the re-centring on the anchor and
        the distinctness test); ``'same'``: ``hat_shape`` (beyond the paper). ``'lines'``
        (default): a target flying past tree lines, hillsides and cloud banks keeps its peak —
        the horizontal and vertical rims of that clutter, which the rectangle's filter keeps
        inside the template's window next to the target, are background for the lines — while
        the wide searches (the detection stripe, TM-outside) and the MF keep the rectangle,
        whose local contrast made fewer false detections there. On 60 fresh flights
        (docs/vision.md §8.0.13): TM-inside measured 14 % more frames, CD +0.6 / +2.3 / +3.6
        points (ft1 / ft2 / ft3 means), CD and FA+WD together on 51 of 60 flights instead of
        47 (on 16 flights simulated afterwards 10 instead of 8), the ft1 pixel error std
        ≤ 0.34 px on all 32 ft1 flights.

    Target model, sub-pixel, covariance (beyond the paper)
    ------------------------------------------------------
    target_span_m : float
        Target extent across, m (0.8 m octocopter: ~15 px at 53 m with f ≈ 1000 px).
    target_aspect : float
        Apparent height / width of the target (15×10 px → 0.67).
    subpixel : {'gaussian', 'quadratic', 'none'}
        Sub-pixel NCC peak: 3×3 fit of ``log γ`` (default; measured 0.01–0.05 px RMS on
        synthetic targets, slightly better than the quadratic), of ``γ``, or the integer peak.
    tm_cov_scale, tm_cov_floor_px : float
        Calibration k and floor (px) of the NCC peak covariance (:mod:`vision.matching`); the
        tracker adds the template's reference uncertainty to it (:class:`~vision.tracker.
        TrackState`).
    mf_cov_scale, mf_cov_floor_px : float
        Same for the morphological centroid (:mod:`vision.morphology`).

    Template update and scale (Section 4.3 and beyond)
    --------------------------------------------------
    recenter : {'anchor', 'harris', 'centroid', 'none'}
        How the updated template is re-centred: on the peak of the track's first (database)
        template near the measurement (``'anchor'``, the default, beyond the paper:
        :func:`vision.tracker._anchor_recenter`), on the strongest Harris corner (``'harris'``,
        the paper; the corner window is the expected target size, so for a compact target
        its strongest "corner" is the target itself), on the filtered-intensity centroid, or
        not at all. The Harris corner of the simulated octocopter is its body, 1–2.5 px above
        the centroid the labels and the database templates refer to, and each update cut
        there shifts the tracked point until the next detection: on 12 ft1 flights (seeds
        7701–7706, 7751–7753, 7761, 7762, 5001) the v error std was 0.33–0.82 px with
        ``'harris'`` (≤ 0.5 px on 2 flights) and 0.19–0.61 px with ``'anchor'`` (≤ 0.5 px on
        11), with the same CD (±1.3 points) and FA+WD (equal or lower; docs/vision.md §8.0.3).
    recenter_anchor_min : float
        ``recenter='anchor'``: the least γmax of the track's first (database) template near
        the measurement for the update to be cut at its peak (:func:`vision.tracker.
        _anchor_recenter`); below it the update is cut at the measurement.
    recenter_at_detection : bool
        Also re-centre the template cut at a detection. Off: the database template is centred
        by construction, so the detected position has not drifted and the corner's own error
        (~0.1–0.5 px in noise) would only be added to it; the paper re-centres every new
        template, so ``true`` is its literal reading.
    recenter_max_px : float
        Largest re-centring shift accepted, px; a farther corner belongs to the background and
        the template is kept centred on the measurement.
    recenter_keep_offset : bool
        With ``recenter`` ``'harris'`` or ``'centroid'``: re-centre the template so that the
        corner keeps the offset from the reference point
        it had when the track started (measured at the detection), rather than putting the
        corner at the centre (beyond the paper). The strongest corner of the simulated
        octocopter is its body, ~1.5 px above the label centroid (body and legs) that the
        database templates are centred on; re-centring on the corner itself biases the
        tracked position by up to that much (v error std 0.7–0.85 px on ft1 flights, 0.3 px
        without re-centring). Off by default: the offset measured in one detection frame
        is itself noisy, and on the simulated flights the tracks it produced locked onto
        clutter more often (ft3 seed 6103: FA+WD 4 % → 34 %).
    recenter_deadband_px : float
        Smaller shifts are not applied, px: the corner is itself uncertain by ~0.1 px, three
        times the NCC peak, so re-centring every update would add noise rather than remove
        drift (measured on the synthetic sequences: mean error 0.2 px with, 0.03 px without).
    upd_after_mf : bool
        Also renew the template after a morphological-filter success (beyond eq. 7, which
        updates only after TM-inside). TM-inside has just failed although the target was
        found, so the template no longer fits (a new background, an appearance change);
        without a renewal TM-inside stays blind until a re-detection, and the track rests
        on the filter alone.
    scale_adapt : bool
        Resize a template whose range differs from the hinted one by more than ``scale_tol``.
    scale_tol : float
        Relative range difference that triggers a resize.
    det_candidates : int
        Several targets detected in one frame: stripe peaks kept per target for association.
    assoc_tol_px : float
        Several targets: largest distance between a peak and its prediction shifted by the
        common offset, px. The eq. (1)–(2) error is mostly the tracker's attitude error, the
        same for every target, so after removing it the relative error is the DGPS error and
        the non-translational part of the attitude error (tens of px at most).
    det_mf_confirm : bool
        When no stripe peak passes τ_det with the grey-level gate, accept the best
        local-contrast peak without the gate if it is the only one above τ_det in the stripe
        and the morphological filter confirms exactly one blob on it
        (:func:`vision.tracker._det_confirm`; beyond the paper). Aimed at the target in front
        of terrain, where the sky-cut database templates fail the gate. Off by default: on
        six simulated flights (ft1/ft2/ft3, seeds 500x and 610x) it raised CD on one (ft1
        5001: 62.8 → 67.6 %) at the price of more wrong detections there (WD 2.5 → 5.5 %),
        and elsewhere changed CD by −1.6…+0.2 points with FA+WD up to +0.8 points: terrain
        that passes the local-contrast NCC also holds blobs that pass the MF.
    det_mf_agree_px : float
        Largest distance between the NCC peak and the MF blob for ``det_mf_confirm``, px.
    mf_tm_agree_px, mf_tm_agree_min : float
        When the MF finds several candidates while the TM-inside peak missed τ_tr,in with
        γmax ≥ ``mf_tm_agree_min``, the candidate within ``mf_tm_agree_px`` of that peak is
        accepted if it is the only one there (beyond the paper, which gives up on several
        candidates): two independent cues, each too weak alone, agree on one position.
        ``mf_tm_agree_px`` 0 (default) disables it: on the simulated flights 2 px gained
        ≤ 1 point of CD (ft1 seed 5001: 62.8 → 63.8 %, seed 6101 unchanged) and the
        accepted blobs raised the pixel error std (0.45 → 0.62 px in v).
    assoc_hint_check : bool
        Several targets: refuse a measurement that fits another target's eq. (1)-(2) hint
        better than its own (:meth:`vision.tracker.Tracker._hint_conflict`, beyond the
        paper); off reproduces the previous association (claimed pixels and joint detection
        only), under which the two deputies of ``ft1-2dep`` swapped identities.
    assoc_memory_s : float
        Several targets: how long the last measured common offset (measured pixel − eq.
        (1)-(2) prediction) is used to tell the targets apart when no other target has been
        measured in the frame, s. The offset is mostly the slowly varying heading error of
        the autopilot; on the simulated flights it changes by a median 10–35 px over 1–5 s,
        against hundreds of pixels between two deputies.
    tr_relative_motion : bool
        Propagate the previous LOS with the relative velocity (the extension the paper
        proposes after eq. 4: "using the velocities of the two aircraft estimated by the
        corresponding onboard navigation systems"): ``TargetInput.rho_n_rate`` when given,
        else the difference of two successive broadcast relative positions; off = eq. (4).
        On by default: on the simulated flights at 1 Hz the target falls inside the 50×50 px
        window in 56–83 % of the frames with eq. (4) and in 92–96 % with the velocities
        (the paper reports 90 % for its flights).
    W_out_scale : float
        TM-outside searches a window ``W_out_scale`` times the tracking window around the
        prediction (beyond the paper, which searches the whole image: ``0``). With the
        velocity-aided prediction the target leaves the 50×50 window in 4–8 % of the frames
        and then lies within ~40 px of the prediction, while a whole-image search with a
        small template finds look-alike clutter hundreds of pixels away (on the simulated
        flights most whole-image TM-outside matches were such wrong detections, and each one
        moved the track onto the clutter).
    tm_out_outside_fov : bool
        Run TM-outside also when the tracking prediction puts the target more than half a
        window outside the image. Off (default): the frame-to-frame attitude change is
        accurate, so the target has left the field of view (a 360° turn) and a whole-image
        match could only be a false alarm; the track coasts towards deletion instead.
    det_templates : int
        When ``select_template`` offers several database templates (a list, best first), the
        detector tries up to this many and keeps the highest γmax (one threshold τ_det for
        all). Beyond the paper, which matches the one template of the hinted range. Each
        template more is one more chance for clutter anywhere in the full-width stripe to pass
        τ_det (multiple testing): on the current presets the third of a bin's three templates
        added wrong detections over terrain, 2 against 3 (flights of §8.0 in docs/vision.md):
        ft3 8872 FA+WD 8.1 → 0 % (CD 75.0 → 79.8), ft3 8871 2.9 → 1.05 %, ft2 8871
        0.83 → 0.28 %, equal on ft1 and ft1-2dep; the second one still finds the target
        where the best-contrast one alone does not (1: ft1 8862 CD 92.5 → 89.5 %).
    tm_unique : bool
        Template matching inside the window (TM-inside, TM-outside) must have exactly one
        peak above its threshold (beyond the paper, which takes γmax alone; the MF's rule
        "exactly one candidate" applied to the NCC): when the best score elsewhere in the
        window (:attr:`vision.matching.MatchResult.score2`, farther than one target size from
        the maximum) also passes, the match is ``tm_ambiguous`` and the MF takes over. A
        template updated by eq. (7) must pass the same test in its own frame, or the update
        is refused (``UPD:not_distinct``). Measured on simulated flights (ft1 5001, ft2 5002,
        ft3 6103): of the TM-inside matches above 0.86, the wrong ones (> τ_pix off) had a
        second peak of median 0.97 (a template cut on the horizon sliding along it), the right
        ones ≤ 0.84 in 99 % of the frames.
    tm_resolve_margin : float
        An ambiguous TM-inside match (``tm_unique``) keeps its best peak when that peak beats
        the rival (:attr:`vision.matching.MatchResult.uv2`) by at least this NCC margin *and*
        lies closer to the tracking prediction, provided the previous frame was measured (a
        coasted prediction drifts); ``0`` = off, every ambiguous match refused (beyond the
        paper; ``TM_IN:resolved`` in the detail). A target flying just above a ridge or a
        cloud bank has a rival peak on the edge below it; refusing both lost the target for a
        few frames, and the coasted prediction then slid onto the edge (ft1 7821: CD 92.96 →
        98.24 %, WD 3.27 → 0 %). Measured on 28 flights (docs/vision.md §8.0.6): never worse
        on ft1; 0.01 let a near-tie pick the edge (ft1 7824 WD 0.5 → 3.8 %), and without the
        previous-frame condition a drifted prediction picked it (ft1 7832 WD 5.0 → 9.3 %).
    det_widen : float
        After ``det_widen_after`` consecutive detections that searched the stripe and found
        nothing above τ_det, the detector searches a stripe ``det_widen`` times taller (same
        template, same threshold; ``1`` = the paper's stripe only, with ``det_full_after``
        0; beyond the paper). The
        autopilot's tilt error after a turn puts the target 50–270 px off the hinted row, out
        of the paper's 100 px stripe for tens of frames; with ``det_widen_deleted`` off, the
        first search after a deletion still uses the paper's stripe.
        Measured (docs/vision.md §8.0.8): ft2 CD 80.2 → 86.4 % mean on four flights, ft1
        7822 95.7 → 99.5 %, FA+WD unchanged within one frame, the real sequences identical.
    det_widen_after : int
        Number of consecutive failed searches (no match, below τ_det, at the border) after
        which the detector widens its stripe (``det_widen``); an empty or off-image stripe
        does not count. Reset by a detection, and by a track deletion unless
        ``det_widen_deleted``.
    det_memory : bool
        When a track is deleted, remember its last image template; the detector tries it
        besides the database template (the higher γmax wins, same threshold τ_det). After a
        short absence it fits the target much better than a template from another flight.
    tr_anchor : bool
        When the track's own template fails (TM-inside, then TM-outside), match the template
        the track was detected with (the database template: centred, drift-free) in the same
        search, same thresholds; on a success the track's template is renewed there (beyond
        the paper). A template cut from the image carries the background it was cut on, and
        once the target has crossed clutter it fits neither any more, while eq. (7) renews it
        only while it still matches. Set by ``coopnav track-sequence`` (where the database
        template is the first frame's box); off on the simulated flights, whose database
        templates were cut on other flights.
    mf_verify_min : float
        A morphological candidate is accepted only if the track's template or its anchor
        matches it (NCC within ±2 px of the centroid, the matching input of ``tm_prefilter``)
        at least this well (beyond the paper, whose filter accepts any single blob of the
        window: a lamp or a fitting on a mast then holds the track frame after frame).
        −1 (default): off, also in ``coopnav track-sequence``: on the development thermal-IR
        sequences 0.5 removed the lock-ons on a tower lamp (seq18 replayed from frame 300:
        FA+WD 8.8 → 0 %) but cost more CD where the target overlaps clutter for a second or
        more (seq40 from frame 520: 97.8 → 90.4 %), the refused frames coasting into a
        track deletion.
    mf_verify_snr : float
        ``mf_verify_min`` tests only candidates whose peak is below this many σ_BH above the
        background (beyond the paper): a strongly salient blob is taken without it. 0
        (default): every candidate is tested.
    mf_gate_px : float
        Motion-consistency gate of the morphological filter, px (beyond the paper; 0 = off).
        A candidate farther than this from the tracking prediction (eq. 4 with
        ``tr_relative_motion``) is accepted only if its peak is at least ``mf_gate_snr`` σ_BH
        above the background, else refused (``mf_gated``; :func:`vision.tracker._mf_gate`),
        and TM-outside follows. The filter takes the single blob of the 50×50 window wherever
        it lies, and over terrain, cloud edges and glare such blobs are clutter of the
        target's size just above the thresholds, which the track then follows frame after
        frame. 18 px: the 95th percentile of the distance of the correct measurements from
        the prediction (per-axis σ 5–8 px; simulated ft1–ft3, seeds 7701–7706); there the
        first MF fix of 83 % of the wrong-detection runs lay beyond 15 px. Measured (§8.0.1 of
        docs/vision.md): FA+WD ft2 mean 3.28 → 1.48 %, ft3 1.66 → 1.09 %, ft1 0.59 →
        0.50 %, CD −0.4 / −0.2 / 0 points.
    mf_gate_snr : float
        ``mf_gate_px`` spares candidates at least this salient, σ_BH (beyond the paper). Of
        the MF fixes beyond 18 px from the prediction, 86 % of the correct ones peaked at ≥ 20
        σ (a dark target against sky, after a manoeuvre the prediction missed), 83 % of the
        wrong ones below it (clutter just above ``mf_min_snr`` = 12).
    mf_attach_px : float
        Gate for a morphological candidate that is part of an extended structure, px (beyond
        the paper; 0 = off). The bottom/top-hat isolates a bump of a skyline, a ridge's tip
        or a cloud's edge as well as a target; such a candidate is the end of a region of
        the image that goes on (:func:`vision.morphology.is_attached`: the grey levels cut
        halfway between its core and the local background, the region holding the core
        reaches ``mf_attach_reach_px`` from it). An attached candidate farther than this
        from the tracking prediction is refused (``mf_attached``;
        :func:`vision.tracker._mf_attach_gate`) unless it peaks at ``mf_attach_snr`` σ_BH or
        more; TM-outside follows. On 221 simulated flights nearly every wrong MF fix was
        attached (ft1 / ft2 / ft3: 8 / 56 / 48 of 8 / 61 / 53), against 5 / 19 / 13 % of the
        right ones, and beyond 12 px below 25 σ the wrong ones were the majority (0 / 14 / 3
        right against 2 / 24 / 17 wrong); docs/vision.md §8.0.17.
    mf_attach_snr : float
        ``mf_attach_px`` spares attached candidates at least this salient, σ_BH.
    mf_attach_reach_px : int
        Half-size of the box :func:`vision.morphology.is_attached` examines, px, ≥ 7 (the box
        holds a 6-px background ring): a region that reaches this far from the candidate is
        more than a target (the targets of the presets span 4–16 px).
    det_attach_gamma : float
        A detection peak below this γ is refused (``det_attached``, a failed search) when it
        is part of an extended structure (:func:`vision.morphology.is_attached` with the
        template's polarity and ``mf_attach_reach_px``; beyond the paper; 0 = off). The
        detections that started wrong tracks on ft2/ft3 were mostly such peaks just above
        τ_det on a skyline bump or a ridge's tip; a target touching the terrain matches its
        sky-cut template far below τ_det, and an isolated peak is never refused. Of the
        attached detections below 0.88 on 179 simulated ft2/ft3 flights, 23 were wrong and
        15 right (isolated: 17 wrong of 1548); docs/vision.md §8.0.17. A start at a known
        position (:meth:`vision.tracker.Tracker.start`) is not gated.
    tm_gate_px : float
        Consistency gate of TM-inside, px (beyond the paper; 0 = off, the paper's TM-inside).
        A TM-inside match farther than this from the tracking prediction is refused
        (``tm_gated``; :func:`vision.tracker._tm_gate`) when it is also not distinct (second
        peak ≥ ``tm_gate_g2``) and unlike the template in grey levels (grey-level NCC <
        ``tm_gate_raw``); the MF and TM-outside follow. These were matches of a template
        cut against sky on the dark bumps of a skyline (bright sky, cloud or a saturated
        sun-glare band above), 20–30 px from the target. 18 px: as ``mf_gate_px``. Tuning
        flights (§8.0.2 of docs/vision.md): FA+WD mean ft1 0.50 → 0.17 %, ft2 1.48 →
        1.11 %, ft3 1.09 → 0.83 %, CD +0.3 / +0.8 / +0.2 points, no flight lower; 15–21 px
        give the same.
    tm_tie_g2 : float
        A TM-inside match *within* ``tm_gate_px`` of the prediction is refused
        (``TM_GATE:tie``; :func:`vision.tracker._tm_tie_gate`) when its ``tm_unique`` rival
        scores at least this and the rival's grey-level NCC passes ``tm_gate_raw`` while the
        match's does not (beyond the paper; 0 = off). A target flying just above a ridge:
        when its own peak dipped below τ_tr,in, a bump of the skyline 12–15 px below it (terrain
        where the template has sky) was the unique match. On 28 fresh flights (docs/vision.md
        §8.0.10) it fired six times, five on wrong matches; ft1 FA+WD = 0 on 12 of 14 flights
        instead of 10, nothing else changed; 0.85 the same, 0.75 one more wrong match refused.
    tm_rival_px : float
        When TM-inside is ambiguous or refused by its gate (``tm_gate_px``, ``tm_tie_g2``), the
        previous frame was measured and the match's ``tm_unique`` rival lies within
        ``tm_gate_px`` of the prediction and resembles the template in grey levels
        (≥ ``tm_gate_raw``) while the match does not, the MF keeps the one candidate within
        this radius of the rival, if there are several (``TM_RIVAL:(…)`` in the detail;
        :func:`vision.tracker._grey_rival`; beyond the paper; 0 = off). Two cues, the local
        contrast and the grey levels, agree on the rival; the MF measures it. On 60 fresh
        flights (docs/vision.md §8.0.12) it fired 42 times: 39 MF picks, every one within
        10 px of the truth; CD higher on 12 flights, lower on one.
    tm_gate_raw : float
        ``tm_gate_px``: least grey-level NCC of the template at the match for a far,
        non-distinct match to be kept (beyond the paper); 0.5, as ``tm_raw_min`` (0.4–0.6
        give the same on the tuning flights).
    tm_gate_g2 : float
        ``tm_gate_px``: only matches whose second score (beyond one target size from the
        maximum, ``MatchResult.score2``) is at least this are refused (beyond the paper; 0:
        every far, grey-inconsistent match). 0.6 (0.55–0.65 give the same); 0 refused
        correct matches in front of terrain and cost ft2 7703 4.7 points of CD; 0.7 let a
        wrong skyline match with rival 0.69 through on ft2 7701 (CD 49.3 → 46.5 %).
    tr_innov_carry : float
        Innovation carry of the tracking prediction (beyond the paper; 0 = eq. (4) alone).
        The windows are centred on eq. (4) plus this fraction of the image rate at which the
        template matches (TM-inside or TM-outside) lay off their eq. (4) predictions, times
        the time since the last one: per axis the rate the last two matches agree on (the
        smaller, when of the same sign; else 0), so that a drift is followed and a one-frame
        glitch of the attitude hint or a single wrong match is not; a morphological fix or a
        detection clears it (``TrackState.innov_rate``, px/s). The autopilot's heading error
        drifts smoothly (correlation time tens of seconds), so the motion eq. (4) leaves
        unexplained persists from frame to frame (correlation ≈ 0.76); in turns it put the
        target 25–35 px off the prediction frame after frame, at the edge of the 50×50 window.
        0.5 (§8.0.4 of docs/vision.md, 33 flights): ft1 CD met on 10 of 12 flights instead of
        8, FA+WD = 0 on 9 instead of 8 (mean 0.13 → 0.06 %); ft2 mean FA+WD 1.11 → 0.91 %, CD
        met on 2 of 10 instead of 1; ft3 mean FA+WD 1.22 → 1.34 %, CD −0.1 point.
    tr_register : bool
        Correct the tracking prediction by the background's motion (beyond the paper;
        :mod:`vision.registration`): a ``reg_patch_w × reg_patch_h`` patch of the last frame
        in which the target was measured, centred on it, is matched in the current frame
        within ``reg_radius_px`` of where eq. (4)'s attitude change puts it; the difference
        (its posterior mean given a ``reg_prior_px`` prior, so that a straight horizon
        corrects only the axis across it) is the autopilot's error at the target and is added
        to the prediction. No correction when the patch is flat, its peak below
        ``reg_min_score`` or on the search's edge (``REG:…`` in ``detail``).
    reg_always : bool
        Register before TM-inside in every tracked frame (the window is centred on the
        registered prediction); off: only after TM-inside failed in the eq. (4) window, which
        is then searched again in the registered one.
    reg_patch_w, reg_patch_h : int
        Registration patch, px (odd).
    reg_radius_px : int
        Offsets searched around the attitude-based position, px per axis (≈ 3σ of the
        autopilot's attitude-change error).
    reg_prior_px : float
        1σ per axis of the attitude-based prediction's error, px (the registration's prior).
    reg_min_score : float
        Lowest NCC of the registration patch accepted.
    reg_innov_carry : float
        ``tr_innov_carry`` for a registered prediction: the fraction of the rate at which the
        template matches lay off the *registered* prediction that is carried (the background's
        parallax and drift, smooth; the autopilot's per-frame noise no longer in it).
    mf_near_px : float
        With a registered prediction (``tr_register``), a morphological candidate within this
        radius of it needs only ``mf_near_snr`` instead of ``mf_min_snr``, and when it is the
        only one there it is taken whatever lies farther in the window (beyond the paper;
        :func:`vision.morphology.morphological_detect` ``near_uv``; ``MF_NEAR`` in
        ``detail``). 0: off.
    mf_near_snr : float
        The SNR bar inside ``mf_near_px``, σ.
    mf_near_chain : int
        The rule applies only while at most this many MF fixes follow the last template match
        or detection (``TrackState.n_mf``): the registration moves the prediction with the
        background, so a chain of such fixes could follow a static clutter blob.
    mf_near_cov_px : float
        Standard deviation added per axis to the covariance of a fix taken by the rule, px.
    reg_lock_px : float
        Delete a track that follows the background (beyond the paper; needs
        ``tr_register``). A measurement is tested when the hinted relative motion since the
        last one is at least ``reg_lock_min_px``: the background under the last measurement
        is registered again without the target (a hole of three target sizes,
        :func:`vision.registration.register_background` ``hole_wh``), and two hypotheses are
        weighed with the registration's, the measurement's and ``reg_lock_sigma_px`` of
        covariance — the measurement on that background point (clutter) or on that point
        plus the hinted relative motion (the target). Clutter when the first is inside its
        95 % χ²(2) region, the second outside its 99.9 % one and the measurement within
        ``reg_lock_px`` of the point (``REG_LOCK(n:glued/rel)`` in ``detail``); at the
        ``reg_lock_n``-th such measurement in a row the track is deleted (reason
        ``background_lock``, ``TRACK_DELETED(lock)``); the count runs over the track's
        measurements. The deleted track keeps no template for ``det_memory`` beyond the one
        it already had: its last one is the clutter's. 0: off.
    reg_lock_min_px, reg_lock_sigma_px : float
        The smallest hinted relative motion tested, px, and its 1σ per axis (the relative
        velocity's error and the clutter's own parallax), px.
    reg_lock_n : int
        Consecutive clutter measurements that delete the track.
    tm_out_reg_px : float
        With a registered prediction (``tr_register``), a TM-outside match farther than this
        from it is refused (``tm_gated``, ``TM_OUT:tm_gated(γ);TM_GATE:far_registered(<d>px)``;
        beyond the paper). TM-outside searches ``W_out_scale`` × the window after TM-inside
        and the MF failed; on terrain its matches were right 8 times of 38, and with the
        registration the right ones lie within 50 px of the prediction but for 6 of 264 (the
        wrong ones 5–91 px). 0: off.
    tr_rel_align : bool
        Turn the hinted relative velocity with the measured LOS before ``tr_relative_motion``
        adds it (:func:`vision.hints.predict_tracking` ``rho_n_prev``; beyond the paper):
        the velocity is given in NED, the measured LOS is taken to NED with the autopilot's
        heading, which may be tens of degrees off; unaligned, ``sin ψ`` of the radial
        velocity appears as motion across the image (ft2 7814: 12.5 px a frame where the
        target moved 2.3 px).
    det_widen_deleted : bool
        A track deletion leaves ``det_widen_after`` failed searches behind, so that the first
        search after it already uses the taller stripe (``det_widen``). One target only: a
        :class:`~vision.tracker.Tracker` with several ignores it (their joint detection in the
        taller stripe finds the other deputies' candidates too and is ambiguous more often;
        ft1-2dep 8931: CD 74.3 → 69.4 % with it).
    det_full_after : int
        After this many consecutive failed searches, the detector searches every row of the
        image (the hinted template, τ_det), wherever the hinted row lies — also off the
        image, where the paper's stripe would be empty (``empty_stripe``): after a turn the
        autopilot's tilt error put the target up to 500 px off it, in view. 0: off.
    tm_gate_nofail : bool
        A frame whose TM-inside match was refused by ``tm_gate_px`` and which found nothing
        else does not count towards ``N_d`` (beyond the paper). Off: on the tuning flights it
        lowered ft2's FA+WD further (1.11 → 0.79 %, through different track histories on two
        flights, no clear mechanism) but a track can then coast on refusals without bound.

    Metrics
    -------
    tau_pix : float
        Pixel error threshold for CD vs WD, px, paper 10.
    """

    tau_det: float = 0.86
    tau_tr_in: float = 0.86
    tau_tr_out: float = 0.86
    tau_upd: float = 0.87
    W_v_det: int = 100
    W_u_tr: int = 50
    W_v_tr: int = 50
    N_d: int = 3
    n_BH: float = 6.0
    bh_stats: str = "robust"
    polarity: str = "auto"
    se_scale: float = 1.5
    mf_merge_px: float = 1.5
    mf_min_blob_px: int = 4
    mf_min_blob_frac: float = 0.1
    mf_max_blob_frac: float = 4.0
    mf_split_frac: float = 0.5
    mf_grey_pick: float = 0.0
    mf_dominant: float = 2.0
    mf_chain_gamma: float = 0.6
    mf_chain_n: int = 1
    bh_sigma_floor: float = 1.0
    mf_min_snr: float = 12.0
    tm_prefilter: str = "hat"
    tm_raw_min: float = 0.5
    hat_shape: str = "rect"
    tr_hat_shape: str = "lines"
    target_span_m: float = 0.8
    target_aspect: float = 0.67
    subpixel: str = "gaussian"
    tm_cov_scale: float = TM_COV_SCALE
    tm_cov_floor_px: float = 0.01
    mf_cov_scale: float = MF_COV_SCALE
    mf_cov_floor_px: float = 0.07
    recenter: str = "anchor"
    recenter_at_detection: bool = False
    recenter_anchor_min: float = 0.7
    recenter_max_px: float = 3.0
    recenter_deadband_px: float = 0.5
    recenter_keep_offset: bool = False
    upd_after_mf: bool = False
    scale_adapt: bool = True
    scale_tol: float = 0.1
    det_candidates: int = 5
    assoc_tol_px: float = 40.0
    assoc_memory_s: float = 10.0
    mf_tm_agree_px: float = 0.0
    det_mf_confirm: bool = False
    assoc_hint_check: bool = True
    det_mf_agree_px: float = 2.0
    mf_tm_agree_min: float = 0.7
    tr_relative_motion: bool = True
    W_out_scale: float = 3.0
    tm_out_outside_fov: bool = False
    det_templates: int = 2
    det_memory: bool = False
    det_widen: float = 3.0
    det_widen_after: int = 1
    det_widen_deleted: bool = True
    det_full_after: int = 2
    reg_lock_px: float = 3.0
    tr_rel_align: bool = True
    reg_lock_min_px: float = 8.0
    reg_lock_sigma_px: float = 2.0
    reg_lock_n: int = 2
    tr_anchor: bool = False
    mf_verify_min: float = -1.0
    mf_verify_snr: float = 0.0
    tm_unique: bool = True
    tm_resolve_margin: float = 0.02
    mf_gate_px: float = 18.0
    mf_gate_snr: float = 20.0
    mf_attach_px: float = 12.0
    mf_attach_snr: float = 25.0
    mf_attach_reach_px: int = 40
    det_attach_gamma: float = 0.88
    tm_out_reg_px: float = 50.0
    tm_gate_px: float = 18.0
    tm_tie_g2: float = 0.8
    tm_rival_px: float = 3.0
    tm_gate_raw: float = 0.5
    tm_gate_g2: float = 0.6
    tm_gate_nofail: bool = False
    tr_innov_carry: float = 0.5
    tr_register: bool = True
    reg_always: bool = True
    reg_patch_w: int = 97
    reg_patch_h: int = 65
    reg_radius_px: int = 30
    reg_prior_px: float = 10.0
    reg_min_score: float = 0.7
    reg_innov_carry: float = 1.0
    mf_near_px: float = 5.0
    mf_near_snr: float = 8.0
    mf_near_chain: int = 1
    mf_near_cov_px: float = 1.0
    tau_pix: float = 10.0

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            val = getattr(self, f.name)
            kind = f.type
            if kind == "bool":
                if not isinstance(val, bool):
                    raise ValueError(f"TrackerParams.{f.name}: {val!r} must be a bool")
            elif kind == "int":
                if isinstance(val, bool) or not isinstance(val, int):
                    raise ValueError(f"TrackerParams.{f.name}: {val!r} must be an int")
            elif kind == "float":
                if isinstance(val, bool) or not isinstance(val, (int, float)):
                    raise ValueError(f"TrackerParams.{f.name}: {val!r} must be a number")
                if not math.isfinite(val):
                    raise ValueError(f"TrackerParams.{f.name}: {val!r} must be finite")
                object.__setattr__(self, f.name, float(val))
            elif kind == "str" and val not in _CHOICES[f.name]:
                raise ValueError(f"TrackerParams.{f.name}: {val!r} not in {_CHOICES[f.name]}")
        for name in ("tau_det", "tau_tr_in", "tau_tr_out", "tau_upd", "tm_raw_min",
                     "mf_tm_agree_min", "recenter_anchor_min", "mf_verify_min", "tm_gate_raw",
                     "mf_grey_pick", "mf_chain_gamma", "det_attach_gamma"):
            if not -1.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"TrackerParams.{name}: {getattr(self, name)} not in [-1, 1]")
        positive = ("W_v_det", "W_u_tr", "W_v_tr", "N_d", "n_BH", "target_span_m",
                    "target_aspect", "tm_cov_scale", "mf_cov_scale", "tau_pix", "mf_max_blob_frac",
                    "det_candidates", "assoc_tol_px", "det_templates", "det_widen_after",
                    "mf_chain_n", "reg_prior_px", "reg_lock_n", "mf_attach_reach_px")
        for name in positive:
            if getattr(self, name) <= 0:
                raise ValueError(f"TrackerParams.{name}: {getattr(self, name)} must be > 0")
        non_negative = ("W_out_scale", "mf_min_snr", "mf_merge_px", "mf_min_blob_px",
                        "mf_min_blob_frac", "bh_sigma_floor", "tm_cov_floor_px",
                        "mf_cov_floor_px", "recenter_max_px", "scale_tol", "recenter_deadband_px",
                        "assoc_memory_s", "mf_tm_agree_px", "det_mf_agree_px", "mf_verify_snr",
                        "mf_gate_px", "mf_gate_snr", "tm_gate_px", "tm_gate_g2", "tm_tie_g2",
                        "tm_rival_px", "mf_dominant", "mf_chain_gamma",
                        "tr_innov_carry", "tm_resolve_margin", "mf_near_px", "mf_near_snr", "mf_near_chain",
                        "mf_near_cov_px",
                        "reg_innov_carry", "reg_min_score", "det_full_after", "reg_lock_px",
                        "reg_lock_min_px", "reg_lock_sigma_px", "tm_out_reg_px", "mf_attach_px",
                        "mf_attach_snr")
        for name in non_negative:
            if getattr(self, name) < 0:
                raise ValueError(f"TrackerParams.{name}: {getattr(self, name)} must be >= 0")
        if not 0.0 <= self.mf_split_frac < 1.0:
            raise ValueError(f"TrackerParams.mf_split_frac: {self.mf_split_frac} not in [0, 1) "
                             "(0 = off)")
        if self.det_widen < 1.0:
            raise ValueError(f"TrackerParams.det_widen: {self.det_widen} must be >= 1 (1 = the "
                             "paper's stripe only)")
        if self.reg_patch_w < 3 or self.reg_patch_h < 3 or self.reg_radius_px < 2:
            raise ValueError(f"TrackerParams.reg_patch_w/reg_patch_h/reg_radius_px: "
                             f"{self.reg_patch_w}/{self.reg_patch_h}/{self.reg_radius_px} must "
                             "be >= 3/3/2 px")
        if self.mf_attach_reach_px < ATTACH_MIN_REACH_PX:
            raise ValueError(f"TrackerParams.mf_attach_reach_px: {self.mf_attach_reach_px} "
                             f"must be >= {ATTACH_MIN_REACH_PX} px (the box must hold its "
                             "background ring)")
        if self.se_scale < 1.0:
            raise ValueError(f"TrackerParams.se_scale: {self.se_scale} must be >= 1 (the "
                             "element must not fit inside the target)")

    # ------------------------------------------------------------------ construction helpers
    @classmethod
    def keys(cls) -> tuple[str, ...]:
        """Names of all parameters."""
        return tuple(f.name for f in dataclasses.fields(cls))

    def to_dict(self) -> dict[str, Any]:
        """Plain ``{name: value}`` dict (JSON-serialisable)."""
        return dataclasses.asdict(self)

    def replace(self, **changes: Any) -> TrackerParams:
        """A copy with some fields changed (validated); unknown names raise ValueError."""
        unknown = sorted(set(changes) - set(self.keys()))
        if unknown:
            raise ValueError(f"TrackerParams: unknown parameter(s) {unknown}; "
                             f"valid: {', '.join(self.keys())}")
        return dataclasses.replace(self, **changes)

    @classmethod
    def from_mapping(cls, values: Mapping[str, Any]) -> TrackerParams:
        """Defaults overridden by a mapping (e.g. a scenario file's ``vision:`` section)."""
        return cls().replace(**dict(values))

    def for_rate(self, rate_hz: float, coast_s: float = 3.0,
                 mf_chain_s: float = 1.0) -> TrackerParams:
        """The same parameters with ``N_d`` and ``mf_chain_n`` for another frame rate.

        ``N_d = max(1, ceil(coast_s · rate_hz))``: the track survives ``coast_s`` seconds of
        failures whatever the rate (3 frames at the paper's 1 Hz, 90 at 30 Hz).
        ``mf_chain_n = max(1, ceil(mf_chain_s · rate_hz))``: the MF may measure the target
        alone for ``mf_chain_s`` seconds before ``mf_chain_gamma`` asks for the template
        (1 frame at 1 Hz, 30 at 30 Hz: a target passing behind a pole in a video).
        """
        if not math.isfinite(rate_hz) or rate_hz <= 0:
            raise ValueError(f"rate_hz: {rate_hz} must be > 0")
        if not math.isfinite(coast_s) or coast_s <= 0:
            raise ValueError(f"coast_s: {coast_s} must be > 0")
        if not math.isfinite(mf_chain_s) or mf_chain_s <= 0:
            raise ValueError(f"mf_chain_s: {mf_chain_s} must be > 0")
        return self.replace(N_d=max(1, math.ceil(coast_s * rate_hz - 1e-9)),
                            mf_chain_n=max(1, math.ceil(mf_chain_s * rate_hz - 1e-9)))

    def replace_from_strings(self, items: Iterable[str]) -> TrackerParams:
        """Apply ``key=value`` overrides (the CLI's ``--set``).

        Parameters
        ----------
        items : iterable of str
            E.g. ``["tau_det=0.81", "polarity=both", "scale_adapt=false"]``.

        Returns
        -------
        TrackerParams

        Raises
        ------
        ValueError
            Naming the offending item: no ``=``, an unknown key (the valid ones are listed),
            or a value that does not parse as the key's type or fails validation.
        """
        types = {f.name: f.type for f in dataclasses.fields(self)}
        changes: dict[str, Any] = {}
        for item in items:
            if not isinstance(item, str) or "=" not in item:
                raise ValueError(f"--set {item!r}: expected key=value")
            key, _, text = item.partition("=")
            key, text = key.strip(), text.strip()
            if key not in types:
                raise ValueError(f"--set {item!r}: unknown parameter {key!r}; "
                                 f"valid: {', '.join(types)}")
            changes[key] = _parse(key, types[key], text)
        try:
            return self.replace(**changes)
        except ValueError as exc:
            raise ValueError(f"--set: {exc}") from None


def _parse(key: str, kind: str, text: str) -> Any:
    if kind == "bool":
        low = text.lower()
        if low in _TRUE:
            return True
        if low in _FALSE:
            return False
        raise ValueError(f"--set {key}={text!r}: not a bool (true/false, yes/no, 1/0)")
    if kind == "int":
        try:
            val = float(text)
        except ValueError:
            raise ValueError(f"--set {key}={text!r}: not an integer") from None
        if not math.isfinite(val) or val != int(val):
            raise ValueError(f"--set {key}={text!r}: not an integer")
        return int(val)
    if kind == "float":
        try:
            val = float(text)
        except ValueError:
            raise ValueError(f"--set {key}={text!r}: not a number") from None
        if not math.isfinite(val):
            raise ValueError(f"--set {key}={text!r}: not finite")
        return val
    if kind == "str":
        if text not in _CHOICES[key]:
            raise ValueError(f"--set {key}={text!r}: not one of {_CHOICES[key]}")
        return text
    raise ValueError(f"--set {key}: unsupported parameter type {kind}")  # pragma: no cover
